//! Parts from image masks and polygon files, and the refusals a user sees.

use std::path::{Path, PathBuf};

use graspline_proto::Material;
use graspline_sim::Part;
use graspline_sim::load::{
    LoadError, MaskReading, PartColour, PartPixels, Threshold, part_from_image, part_from_json,
    read_part,
};
use image::{GrayImage, Luma};
use tempfile::TempDir;

/// A file path in a directory of its own, removed with it when dropped.
struct TempPath {
    _dir: TempDir,
    path: PathBuf,
}

impl std::ops::Deref for TempPath {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<Path> for TempPath {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

fn temp_path(name: &str) -> TempPath {
    let dir = tempfile::Builder::new()
        .prefix("graspline-loaders-")
        .tempdir()
        .unwrap();
    let path = dir.path().join(name);
    TempPath { _dir: dir, path }
}

fn png(w: u32, h: u32, white: impl Fn(u32, u32) -> bool) -> TempPath {
    let path = temp_path("mask.png");
    GrayImage::from_fn(w, h, |x, y| Luma([if white(x, y) { 255 } else { 0 }]))
        .save(&path)
        .unwrap();
    path
}

/// A red mask whose `opaque` pixels are opaque and the rest transparent.
fn rgba_png(w: u32, h: u32, opaque: impl Fn(u32, u32) -> bool) -> TempPath {
    let path = temp_path("alpha.png");
    image::RgbaImage::from_fn(w, h, |x, y| {
        image::Rgba([200, 30, 30, if opaque(x, y) { 255 } else { 0 }])
    })
    .save(&path)
    .unwrap();
    path
}

/// Asserts `area` is within a `share` of `expected`.
fn assert_area_within(area: f32, expected: f32, share: f32) {
    assert!(
        (area - expected).abs() / expected < share,
        "{area} vs {expected}"
    );
}

#[test]
fn a_15_x_30_px_rectangle_at_2_mm_per_px_is_a_3_x_6_cm_part() {
    let path = png(64, 64, |x, y| {
        (10..25).contains(&x) && (20..50).contains(&y)
    });
    let (part, _) = part_from_image(&path, 2.0, Material::Steel, PartColour::Auto).unwrap();
    let (lo, hi) = part.polygon.bounds();
    let size = hi - lo;
    // Traced at 4x, the outline sits 1/8 px (0.25 mm) inside each edge.
    assert!(
        (size.x - 0.03).abs() < 0.0006 && (size.y - 0.06).abs() < 0.0006,
        "{size:?}"
    );
    assert!(
        (lo.x - 0.020).abs() < 0.0006 && (lo.y - 0.040).abs() < 0.0006,
        "{lo:?}"
    );
    assert!(
        part.polygon.points().len() <= 8,
        "simplified to its corners: {:?}",
        part.polygon.points()
    );
}

#[test]
fn a_black_part_on_white_and_a_part_on_a_transparent_background_load_alike() {
    let inside = |x: u32, y: u32| (10..25).contains(&x) && (20..50).contains(&y);
    let (white_on_black, pixels) =
        part_from_image(&png(64, 64, inside), 2.0, Material::Steel, PartColour::Auto).unwrap();
    assert_eq!(pixels, PartPixels::White);
    let (black_on_white, pixels) = part_from_image(
        &png(64, 64, |x, y| !inside(x, y)),
        2.0,
        Material::Steel,
        PartColour::Auto,
    )
    .unwrap();
    assert_eq!(
        pixels,
        PartPixels::Black,
        "auto reads a white sheet's black part"
    );
    assert_eq!(white_on_black.polygon, black_on_white.polygon);
    let alpha = rgba_png(64, 64, inside);
    let (alpha, pixels) = part_from_image(&alpha, 2.0, Material::Steel, PartColour::Auto).unwrap();
    assert_eq!(pixels, PartPixels::Opaque);
    assert_eq!(alpha.polygon, white_on_black.polygon);
    // A hole cut in an opaque sheet.
    let cut = rgba_png(64, 64, |x, y| !inside(x, y));
    let (hole, pixels) = part_from_image(&cut, 2.0, Material::Steel, PartColour::Auto).unwrap();
    assert_eq!(pixels, PartPixels::Transparent);
    assert_eq!(hole.polygon, white_on_black.polygon);
}

/// Saves `image` as `name` (its format by the name) and asserts it loads
/// as the white pixels of `expected`'s outline.
fn assert_loads_as(name: &str, image: &image::DynamicImage, mm_per_px: f32, expected: &Part) {
    let path = temp_path(name);
    image.save(&path).unwrap();
    let (part, pixels) = part_from_image(&path, mm_per_px, Material::Steel, PartColour::Auto)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(pixels, PartPixels::White, "{name}");
    assert_eq!(part.polygon, expected.polygon, "{name}");
}

#[test]
fn a_mask_saved_as_tiff_bmp_or_pnm_loads_as_its_png_does() {
    let l_shape = |x: u32, y: u32| {
        (10..60).contains(&x) && (8..20).contains(&y)
            || (10..22).contains(&x) && (8..50).contains(&y)
    };
    let grey = GrayImage::from_fn(70, 60, |x, y| Luma([if l_shape(x, y) { 255 } else { 0 }]));
    let (from_png, _) = part_from_image(
        &png(70, 60, l_shape),
        1.5,
        Material::Steel,
        PartColour::Auto,
    )
    .unwrap();
    // Machine-vision tools export masks 16 bits deep or as colour, too.
    let deep = image::DynamicImage::ImageLuma16(image::ImageBuffer::from_fn(70, 60, |x, y| {
        Luma([u16::from(grey.get_pixel(x, y).0[0]) * 257])
    }));
    let colour: image::DynamicImage = image::DynamicImage::ImageLuma8(grey.clone())
        .to_rgb8()
        .into();
    let grey = image::DynamicImage::ImageLuma8(grey);
    let saved = [
        ("mask.tif", &deep),
        ("mask.bmp", &colour),
        ("mask.pgm", &grey),
        ("mask8.tiff", &grey),
    ];
    for (name, image) in saved {
        assert_loads_as(name, image, 1.5, &from_png);
    }
}

#[test]
fn a_label_image_of_0_and_1_loads_as_its_black_and_white_mask_does() {
    let inside = |x: u32, y: u32| (10..25).contains(&x) && (20..50).contains(&y);
    let (mask, _) =
        part_from_image(&png(64, 64, inside), 2.0, Material::Steel, PartColour::Auto).unwrap();
    // A segmentation tool's labels, all black to the eye: 8 and 16 bits.
    let deep = |label: u16| {
        image::DynamicImage::ImageLuma16(image::ImageBuffer::from_fn(64, 64, |x, y| {
            Luma([if inside(x, y) { label } else { 0 }])
        }))
    };
    let shallow = GrayImage::from_fn(64, 64, |x, y| Luma([u8::from(inside(x, y))]));
    let saved = [
        ("labels8.png", image::DynamicImage::ImageLuma8(shallow)),
        ("labels16.png", deep(1)),
        ("labels16-3.tif", deep(3)),
    ];
    for (name, image) in saved {
        assert_loads_as(name, &image, 2.0, &mask);
    }
}

#[test]
fn a_black_part_reaching_the_edge_of_a_white_sheet_loads_when_its_colour_is_given() {
    // A black bar across a white image and a black L cropped to its
    // bounding box: both colours touch the border, so only the user knows
    // which is the part. Read as white, the bar is two parts and the L a
    // rectangle of sheet.
    let bar = |x: u32, y: u32| (15..45).contains(&y) && x < 80;
    let bar_png = png(80, 60, |x, y| !bar(x, y));
    assert!(matches!(
        part_from_image(&bar_png, 1.0, Material::Steel, PartColour::Auto),
        Err(LoadError::SeveralParts { count: 2, .. })
    ));
    let (part, pixels) =
        part_from_image(&bar_png, 1.0, Material::Steel, PartColour::Black).unwrap();
    assert_eq!(pixels, PartPixels::Black);
    let white_bar = part_from_image(&png(80, 60, bar), 1.0, Material::Steel, PartColour::White);
    assert_eq!(part.polygon, white_bar.unwrap().0.polygon);
    assert_area_within(part.polygon.area(), 0.08 * 0.03, 0.02);

    let l = |x: u32, y: u32| x <= 20 || y >= 40;
    let l_png = png(60, 60, |x, y| !l(x, y));
    let (sheet, pixels) = part_from_image(&l_png, 1.0, Material::Steel, PartColour::Auto).unwrap();
    assert_eq!(
        pixels,
        PartPixels::White,
        "auto takes white where both touch the border"
    );
    assert_area_within(sheet.polygon.area(), 0.039 * 0.040, 0.02);
    let (part, _) = part_from_image(&l_png, 1.0, Material::Steel, PartColour::Black).unwrap();
    assert_area_within(part.polygon.area(), 0.06 * 0.06 - 0.039 * 0.040, 0.02);
}

#[test]
fn a_part_cropped_to_the_image_edge_loads_whole() {
    // Cropped to its bounding box: a rectangle is the whole image, a disc
    // touches all four edges. Neither reads inside out or as nothing.
    let (rectangle, pixels) = part_from_image(
        &png(15, 30, |_, _| true),
        2.0,
        Material::Steel,
        PartColour::Auto,
    )
    .unwrap();
    assert_eq!(pixels, PartPixels::White);
    let (lo, hi) = rectangle.polygon.bounds();
    let size = hi - lo;
    assert!(
        (size.x - 0.03).abs() < 0.0006 && (size.y - 0.06).abs() < 0.0006,
        "{size:?}"
    );
    assert!(lo.x.abs() < 0.0006 && lo.y.abs() < 0.0006, "{lo:?}");
    let disc = png(100, 100, |x, y| {
        let (dx, dy) = (x as f32 - 49.5, y as f32 - 49.5);
        dx * dx + dy * dy <= 50.0 * 50.0
    });
    let area = part_from_image(&disc, 0.5, Material::Steel, PartColour::Auto)
        .unwrap()
        .0
        .polygon
        .area();
    let expected = std::f32::consts::PI * 0.025 * 0.025;
    assert_area_within(area, expected, 0.02);
}

#[test]
fn a_pixel_hanging_on_by_a_corner_and_specks_are_not_part_of_the_outline() {
    // A rasterised sharp tip ends in a pixel that touches the rest only at
    // a corner; traced with it the outline would pass twice through that
    // corner. A stray pixel elsewhere and a one-pixel hole are specks.
    let rectangle = |x: u32, y: u32| (10..30).contains(&x) && (10..20).contains(&y);
    let (plain, _) = part_from_image(
        &png(40, 30, rectangle),
        2.0,
        Material::Steel,
        PartColour::Auto,
    )
    .unwrap();
    let specked = png(40, 30, |x, y| {
        (rectangle(x, y) && (x, y) != (20, 15)) || (x, y) == (30, 20) || (x, y) == (2, 27)
    });
    let (part, _) = part_from_image(&specked, 2.0, Material::Steel, PartColour::Auto).unwrap();
    // Parting the corner notches it by a quarter of a pixel, which the
    // simplification (to within half a pixel) may carry along an edge.
    let (area, plain_area) = (part.polygon.area(), plain.polygon.area());
    assert_area_within(area, plain_area, 0.02);
    let ((lo, hi), (plain_lo, plain_hi)) = (part.polygon.bounds(), plain.polygon.bounds());
    assert!(
        (lo - plain_lo).norm() < 0.0006 && (hi - plain_hi).norm() < 0.0006,
        "{lo:?} {hi:?} vs {plain_lo:?} {plain_hi:?}"
    );

    // A filled triangle with sharp tips, as a drawing program fills it.
    let (a, b, c) = ((50.0, 50.0), (250.0, 80.0), (150.0, 250.0));
    let side = |p: (f32, f32), q: (f32, f32), x: f32, y: f32| {
        (q.0 - p.0) * (y - p.1) - (q.1 - p.1) * (x - p.0)
    };
    let triangle = png(300, 300, |x, y| {
        let (x, y) = (x as f32, y as f32);
        side(a, b, x, y) >= 0.0 && side(b, c, x, y) >= 0.0 && side(c, a, x, y) >= 0.0
    });
    let (part, _) = part_from_image(&triangle, 0.3, Material::Steel, PartColour::Auto).unwrap();
    let expected = 0.5 * (side(a, b, c.0, c.1)) * 0.0003 * 0.0003;
    let area = part.polygon.area();
    assert_area_within(area, expected, 0.02);
}

#[test]
fn any_image_size_and_scale_works() {
    // A 1000 x 700 px image of a disc 400 px across at 0.1 mm/px: 4 cm.
    let path = png(1000, 700, |x, y| {
        let (dx, dy) = (x as f32 - 500.0, y as f32 - 350.0);
        dx * dx + dy * dy <= 200.0 * 200.0
    });
    let (part, _) = part_from_image(&path, 0.1, Material::Plastic, PartColour::Auto).unwrap();
    let area = part.polygon.area();
    let expected = std::f32::consts::PI * 0.02 * 0.02;
    assert_area_within(area, expected, 0.01);
}

/// A disc of `radius` px at (cx, cy), each pixel's grey its covered
/// share (16 x 16 samples), as resizing or anti-aliasing draws it.
fn soft_disc(w: u32, h: u32, (cx, cy): (f32, f32), radius: f32) -> GrayImage {
    GrayImage::from_fn(w, h, |x, y| {
        let inside = (0..256)
            .filter(|k| {
                let sx = x as f32 + (k % 16) as f32 / 16.0 + 1.0 / 32.0 - cx;
                let sy = y as f32 + (k / 16) as f32 / 16.0 + 1.0 / 32.0 - cy;
                sx * sx + sy * sy <= radius * radius
            })
            .count();
        Luma([(inside * 255 / 256) as u8])
    })
}

#[test]
fn a_soft_edge_is_read_at_mid_grey_and_a_grey_picture_is_not() {
    // 4 cm across at 0.2 mm/px, its edge grey as an anti-aliased mask's.
    let soft = soft_disc(300, 260, (150.3, 129.6), 100.0);
    let greys = soft
        .pixels()
        .filter(|p| (17..239).contains(&p.0[0]))
        .count();
    assert!(greys > 300, "the edge is soft: {greys} grey pixels");
    let path = temp_path("soft.png");
    soft.save(&path).unwrap();
    let (part, pixels) = part_from_image(&path, 0.2, Material::Steel, PartColour::Auto).unwrap();
    assert_eq!(pixels, PartPixels::White);
    assert_area_within(
        part.polygon.area(),
        std::f32::consts::PI * 0.02 * 0.02,
        0.005,
    );

    // The same edge blurred over 9 pixels is no mask: its middle lies
    // more than 3 px from both black and white.
    let blurred = image::imageops::blur(&soft, 3.0);
    let path = temp_path("blurred.png");
    blurred.save(&path).unwrap();
    assert!(matches!(
        part_from_image(&path, 0.2, Material::Steel, PartColour::Auto),
        Err(LoadError::NotBinary { .. })
    ));

    // Nor is a grey part on black, however sharp: grey with no white near.
    let path = temp_path("grey-part.png");
    GrayImage::from_fn(60, 60, |x, y| {
        Luma([if (20..40).contains(&x) && (20..40).contains(&y) {
            180
        } else {
            0
        }])
    })
    .save(&path)
    .unwrap();
    let err = part_from_image(&path, 1.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::NotBinary {
                count: 400,
                x: 20,
                y: 20,
                value: 180,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn bad_masks_are_refused_with_what_is_wrong() {
    let grey = temp_path("grey.png");
    GrayImage::from_fn(20, 20, |x, _| Luma([if x < 10 { 0 } else { 128 }]))
        .save(&grey)
        .unwrap();
    let err = part_from_image(&grey, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::NotBinary {
                count: 200,
                x: 10,
                y: 0,
                value: 128,
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("not a binary mask"), "{err}");

    let empty = png(20, 20, |_, _| false);
    assert!(matches!(
        part_from_image(&empty, 2.0, Material::Steel, PartColour::Auto),
        Err(LoadError::Empty { .. })
    ));

    let two = png(60, 30, |x, y| {
        (5..20).contains(&y) && ((5..20).contains(&x) || (35..50).contains(&x))
    });
    assert!(matches!(
        part_from_image(&two, 2.0, Material::Steel, PartColour::Auto),
        Err(LoadError::SeveralParts { count: 2, .. })
    ));

    let ring = png(40, 40, |x, y| {
        (5..35).contains(&x)
            && (5..35).contains(&y)
            && !((15..25).contains(&x) && (15..25).contains(&y))
    });
    let err = part_from_image(&ring, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(err.to_string().contains("has a hole"), "{err}");
    // Asked to, the loader fills it: the 6 cm square's outline, solid
    // (traced an eighth of a pixel inside the edge, as every outline).
    let filling = MaskReading {
        fill_holes: true,
        ..MaskReading::default()
    };
    let read = read_part(&ring, 2.0, Material::Steel, filling).unwrap();
    assert_eq!((read.pixels, read.holes_filled), (PartPixels::White, 1));
    let filled = read.part;
    assert_area_within(filled.polygon.area(), 0.06 * 0.06, 0.02);
    let solid = png(40, 40, |x, y| (5..35).contains(&x) && (5..35).contains(&y));
    let (square, _) = part_from_image(&solid, 2.0, Material::Steel, PartColour::Auto).unwrap();
    assert_eq!(filled.polygon, square.polygon);

    let big = png(80, 80, |x, y| (5..75).contains(&x) && (5..75).contains(&y));
    let err = part_from_image(&big, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(
        err.to_string().ends_with(
            "must fit a 100 mm square, read at 2 mm per pixel (70 x 70 px): is that the image's scale?"
        ),
        "{err}"
    );
    let thin = png(40, 40, |x, y| (5..35).contains(&x) && (10..14).contains(&y));
    let err = part_from_image(&thin, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(
        err.to_string().ends_with(
            "at least 10 mm is needed, read at 2 mm per pixel (30 x 4 px): is that the image's scale?"
        ),
        "{err}"
    );

    let junk = temp_path("junk.png");
    std::fs::write(&junk, b"not a png at all").unwrap();
    assert!(matches!(
        part_from_image(&junk, 2.0, Material::Steel, PartColour::Auto),
        Err(LoadError::Decode { .. })
    ));
    assert!(matches!(
        part_from_image(&junk, 0.0, Material::Steel, PartColour::Auto),
        Err(LoadError::BadScale { .. })
    ));
    // A JPEG's first bytes: a format the loader does not read.
    let jpeg = temp_path("part.jpg");
    std::fs::write(
        &jpeg,
        [0xFF, 0xD8, 0xFF, 0xE0, 0, 16, b'J', b'F', b'I', b'F', 0],
    )
    .unwrap();
    let err = part_from_image(&jpeg, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(
        err.to_string()
            .ends_with("give the mask in a lossless format: PNG, TIFF, BMP or PNM)"),
        "{err}"
    );
    let missing = temp_path("missing.png");
    let err = part_from_image(&missing, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(
        err.to_string().starts_with(&missing.display().to_string()),
        "{err}"
    );
}

#[test]
fn polygon_files_load_and_bad_ones_say_why() {
    let good = temp_path("part.json");
    std::fs::write(
        &good,
        r#"{"points_mm": [[0, 0], [40, 0], [40, 20], [0, 20]]}"#,
    )
    .unwrap();
    let part = part_from_json(&good, Material::Aluminium).unwrap();
    assert!((part.polygon.area() - 0.0008).abs() < 1e-9);

    let crossed = temp_path("crossed.json");
    std::fs::write(
        &crossed,
        r#"{"points_mm": [[0, 0], [40, 40], [40, 0], [0, 40]]}"#,
    )
    .unwrap();
    let err = part_from_json(&crossed, Material::Aluminium).unwrap_err();
    assert!(err.to_string().contains("crosses itself"), "{err}");

    let typo = temp_path("typo.json");
    std::fs::write(&typo, r#"{"points": [[0, 0], [40, 0], [40, 20]]}"#).unwrap();
    let err = part_from_json(&typo, Material::Aluminium).unwrap_err();
    assert!(err.to_string().contains("points"), "{err}");
}

/// A grey picture (a light part on a mid-grey table, with noise) is
/// refused as it is, and read once a threshold splits it: at a level
/// given, or at Otsu's, which lands between the two greys.
#[test]
fn a_grey_picture_is_read_once_a_threshold_splits_it() {
    let path = temp_path("photo.png");
    let inside = |x: u32, y: u32| (20..60).contains(&x) && (15..45).contains(&y);
    GrayImage::from_fn(80, 60, |x, y| {
        let noise = ((x * 7 + y * 13) % 11) as u8;
        Luma([if inside(x, y) {
            190 + noise
        } else {
            70 + noise
        }])
    })
    .save(&path)
    .unwrap();
    let err = part_from_image(&path, 1.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(matches!(err, LoadError::NotBinary { .. }), "{err}");
    let solid = png(80, 60, inside);
    let (truth, _) = part_from_image(&solid, 1.0, Material::Steel, PartColour::Auto).unwrap();
    for (threshold, level) in [(Threshold::Level(128), 128), (Threshold::Otsu, 0)] {
        let reading = MaskReading {
            threshold: Some(threshold),
            ..MaskReading::default()
        };
        let read = read_part(&path, 1.0, Material::Steel, reading).unwrap();
        assert_eq!(read.part.polygon, truth.polygon, "{threshold:?}");
        assert_eq!(read.size_px, (80, 60));
        let used = read.threshold.unwrap();
        match threshold {
            Threshold::Level(_) => assert_eq!(used, level),
            Threshold::Otsu => assert!((80..190).contains(&used), "Otsu's level {used}"),
        }
    }
    assert_eq!("otsu".parse(), Ok(Threshold::Otsu));
    assert_eq!("100".parse(), Ok(Threshold::Level(100)));
    assert!("255".parse::<Threshold>().is_err());
    assert!("half".parse::<Threshold>().is_err());
}

/// A PNG whose header claims `w` x `h` px: a 1 x 1 image with its IHDR's
/// size (and the chunk's CRC) rewritten. Decoding it would ask for w * h
/// bytes; the header is all a reader needs to refuse it.
fn png_claiming(w: u32, h: u32) -> TempPath {
    let mut bytes = Vec::new();
    GrayImage::from_pixel(1, 1, Luma([255]))
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .unwrap();
    // Signature (8), then IHDR: length (4), "IHDR" (4), width, height, ...
    assert_eq!(&bytes[12..16], b"IHDR");
    bytes[16..20].copy_from_slice(&w.to_be_bytes());
    bytes[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32fast::hash(&bytes[12..29]);
    bytes[29..33].copy_from_slice(&crc.to_be_bytes());
    let path = temp_path("huge.png");
    std::fs::write(&path, &bytes).unwrap();
    path
}

#[test]
fn an_image_too_large_is_refused_from_its_header_before_decoding() {
    for (w, h) in [(20_000, 20_000), (16_385, 10), (10_000, 10_000)] {
        let path = png_claiming(w, h);
        let err = part_from_image(&path, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
        assert!(
            matches!(err, LoadError::TooLarge { .. }),
            "{w} x {h}: {err}"
        );
        let said = err.to_string();
        assert!(
            said.contains(&format!("{w} x {h} px")) && said.contains("huge.png"),
            "{said}"
        );
    }
    // Within the limits, the same trick is an ordinary decode error (the
    // pixel data is a 1 x 1 image's), not a refusal by size.
    let path = png_claiming(100, 100);
    let err = part_from_image(&path, 2.0, Material::Steel, PartColour::Auto).unwrap_err();
    assert!(matches!(err, LoadError::Decode { .. }), "{err}");
}

#[test]
fn a_polygon_file_past_its_limit_is_refused_unread() {
    let path = temp_path("big.json");
    let f = std::fs::File::create(&path).unwrap();
    // Sparse: 65 MiB claimed, nothing written.
    f.set_len(graspline_sim::load::MAX_POLYGON_FILE_BYTES + 1)
        .unwrap();
    let err = part_from_json(&path, Material::Steel).unwrap_err();
    assert!(matches!(err, LoadError::TooLarge { .. }), "{err}");
    assert!(err.to_string().contains("big.json"), "{err}");
}
