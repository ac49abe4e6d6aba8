//! Parts from outside: a binary top-view PNG mask (object pixels white;
//! a soft, anti-aliased edge is read at mid-grey) at a given scale, or a
//! polygon JSON file. Every refusal names the file and
//! what is wrong with it.

use std::io::Read;
use std::path::Path;

use graspline_geometry::math::{Point, Real, bounds};
use graspline_geometry::{Polygon, ShapeError, ShapeLimits};
use graspline_proto::{Material, PhysicalParams};
use imageproc::contours::{BorderType, find_contours};

use crate::objects::Part;

/// Why a part could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The file could not be read.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: String,
        /// Why (part of the message, not a separate cause, so a printed
        /// chain says it once).
        error: std::io::Error,
    },
    /// The PNG does not decode.
    #[error("{path}: not a readable image ({reason})")]
    Decode {
        /// The file.
        path: String,
        /// The decoder's words.
        reason: String,
    },
    /// Grey pixels in what should be a mask, other than a soft edge's.
    #[error(
        "{path}: not a binary mask: {count} pixels are neither black nor white away from the part's edge (first at ({x}, {y}), value {value}); threshold it first"
    )]
    NotBinary {
        /// The file.
        path: String,
        /// How many grey pixels away from the edge.
        count: usize,
        /// First one, column.
        x: u32,
        /// First one, row.
        y: u32,
        /// Its grey value.
        value: u8,
    },
    /// No object pixels.
    #[error("{path}: the mask is empty (no part pixels): nothing to grasp")]
    Empty {
        /// The file.
        path: String,
    },
    /// More than one separate blob.
    #[error("{path}: the mask holds {count} separate parts; give one part per image")]
    SeveralParts {
        /// The file.
        path: String,
        /// How many.
        count: usize,
    },
    /// The scale is not a positive number.
    #[error("{path}: the scale must be a positive number of mm per pixel, got {mm_per_px}")]
    BadScale {
        /// The file.
        path: String,
        /// The scale given.
        mm_per_px: Real,
    },
    /// The outline breaks the shape rules.
    #[error("{path}: {error}")]
    Shape {
        /// The file.
        path: String,
        /// Which rule.
        error: ShapeError,
    },
    /// An image's part is too large or too thin at the scale given: often
    /// the scale, not the part, is wrong.
    #[error(
        "{path}: {error}, read at {mm_per_px} mm per pixel ({width_px} x {height_px} px): is that the image's scale?"
    )]
    OutOfScale {
        /// The file.
        path: String,
        /// Which size rule.
        error: ShapeError,
        /// The scale it was read at.
        mm_per_px: Real,
        /// The part's bounding box in the image, pixels.
        width_px: u32,
        /// The part's bounding box in the image, pixels.
        height_px: u32,
    },
    /// The image or its file is past what is read (checked from the file's
    /// size and the image's header, before anything is decoded).
    #[error("{path}: too large: {what}")]
    TooLarge {
        /// The file.
        path: String,
        /// What is too large, with its size.
        what: String,
    },
    /// The JSON does not parse or lacks fields.
    #[error("{path}: {reason}")]
    Json {
        /// The file.
        path: String,
        /// What serde said.
        reason: String,
    },
}

/// The widest or tallest mask read, px.
pub const MAX_SIDE_PX: u32 = 16_384;

/// The most pixels a mask may have: reading makes an RGBA copy (4 bytes a
/// pixel), which then stays within 256 MiB.
pub const MAX_PIXELS: u64 = 64 << 20;

/// The largest mask file read, bytes: a PNG of the largest mask is far
/// smaller, and nothing past this is read into memory.
pub const MAX_FILE_BYTES: u64 = 256 << 20;

/// The largest polygon file read, bytes (a million points and more).
pub const MAX_POLYGON_FILE_BYTES: u64 = 64 << 20;

/// The bytes of `path`, refused past `limit` before they are read (and no
/// more than that read, whatever the file grows to meanwhile).
fn read_capped(path: &Path, limit: u64) -> Result<Vec<u8>, LoadError> {
    let name = || path.display().to_string();
    let io = |error| LoadError::Io {
        path: name(),
        error,
    };
    let too_large = |size: u64| LoadError::TooLarge {
        path: name(),
        what: format!(
            "the file is {} MiB, over the {} MiB read",
            size >> 20,
            limit >> 20
        ),
    };
    let size = std::fs::metadata(path).map_err(io)?.len();
    if size > limit {
        return Err(too_large(size));
    }
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(limit + 1).read_to_end(&mut bytes))
        .map_err(io)?;
    if bytes.len() as u64 > limit {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Decodes the image in `bytes` after checking its header's size against
/// [`MAX_SIDE_PX`] and [`MAX_PIXELS`], with the decoder's own allocation
/// limit set, so that a small file claiming a huge image is refused at
/// once, not after gigabytes.
fn decode_bounded(name: &str, bytes: &[u8]) -> Result<image::DynamicImage, LoadError> {
    let decode_error = |e: image::ImageError| LoadError::Decode {
        path: name.to_owned(),
        // JPEG is not read: its compression greys a mask's edges and
        // speckles the flat areas near them, so it decodes to no binary
        // mask, and the part's outline would be the codec's guess.
        reason: match e {
            image::ImageError::Unsupported(_) => {
                format!("{e}; give the mask in a lossless format: PNG, TIFF, BMP or PNM")
            }
            _ => e.to_string(),
        },
    };
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| LoadError::Decode {
                path: name.to_owned(),
                reason: e.to_string(),
            })
    };
    let (w, h) = reader()?.into_dimensions().map_err(decode_error)?;
    if w > MAX_SIDE_PX || h > MAX_SIDE_PX || u64::from(w) * u64::from(h) > MAX_PIXELS {
        return Err(LoadError::TooLarge {
            path: name.to_owned(),
            what: format!(
                "the image is {w} x {h} px; masks are read up to {MAX_SIDE_PX} px a side and {} M pixels",
                MAX_PIXELS >> 20
            ),
        });
    }
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_SIDE_PX);
    limits.max_image_height = Some(MAX_SIDE_PX);
    limits.max_alloc = Some(4 * MAX_PIXELS);
    let mut reader = reader()?;
    reader.limits(limits);
    reader.decode().map_err(decode_error)
}

/// Grey values within this distance of 0 or 255 still count as binary
/// (PNG encoders and resizers leave such noise at edges).
const BINARY_TOLERANCE: u8 = 16;

/// How far (pixels, in x and y) a grey pixel may lie from both a black
/// and a white one and still be edge: the soft edge a resized or
/// anti-aliased mask has is 1-3 pixels wide; 3 admits up to 5.
const SOFT_EDGE_REACH: u8 = 3;

/// The grey pixels of a mask, all of them edge (each within
/// [`SOFT_EDGE_REACH`] of a black and of a white pixel): they are read at
/// mid-grey, where an anti-aliased edge's coverage puts the true edge.
/// Grey anywhere else (a photograph, a grey part or background) is no
/// mask: `Err((count, x, y, value))` gives how many such pixels and the
/// first.
fn soft_edge_pixels(grey: &image::GrayImage) -> Result<usize, (usize, u32, u32, u8)> {
    let is_grey = |v: u8| v > BINARY_TOLERANCE && v < 255 - BINARY_TOLERANCE;
    let soft = grey.pixels().filter(|p| is_grey(p.0[0])).count();
    if soft == 0 {
        return Ok(0);
    }
    let near = |pure: fn(u8) -> bool| {
        let seeds = image::GrayImage::from_fn(grey.width(), grey.height(), |x, y| {
            image::Luma([if pure(grey.get_pixel(x, y).0[0]) {
                255
            } else {
                0
            }])
        });
        imageproc::morphology::dilate(
            &seeds,
            imageproc::distance_transform::Norm::LInf,
            SOFT_EDGE_REACH,
        )
    };
    let near_black = near(|v| v <= BINARY_TOLERANCE);
    let near_white = near(|v| v >= 255 - BINARY_TOLERANCE);
    let mut stray = grey.enumerate_pixels().filter(|&(x, y, p)| {
        is_grey(p.0[0])
            && (near_black.get_pixel(x, y).0[0] == 0 || near_white.get_pixel(x, y).0[0] == 0)
    });
    match stray.next() {
        None => Ok(soft),
        Some((x, y, p)) => Err((1 + stray.count(), x, y, p.0[0])),
    }
}

/// Ramer-Douglas-Peucker simplification of a closed outline (in pixels):
/// a traced contour has a vertex per boundary pixel, mostly collinear.
fn simplify(points: &[Point], tolerance: Real) -> Vec<Point> {
    fn rdp(points: &[Point], tolerance: Real, out: &mut Vec<Point>) {
        let (first, last) = (points[0], points[points.len() - 1]);
        let chord = last - first;
        let len = chord.norm();
        let (mut far, mut far_d) = (0, 0.0);
        for (i, p) in points
            .iter()
            .enumerate()
            .skip(1)
            .take(points.len().saturating_sub(2))
        {
            let d = if len > 0.0 {
                (chord.x * (p - first).y - chord.y * (p - first).x).abs() / len
            } else {
                (p - first).norm()
            };
            if d > far_d {
                (far, far_d) = (i, d);
            }
        }
        if far_d > tolerance {
            rdp(&points[..=far], tolerance, out);
            out.pop();
            rdp(&points[far..], tolerance, out);
        } else {
            out.push(first);
            out.push(last);
        }
    }
    if points.len() < 4 {
        return points.to_vec();
    }
    // Split the loop at its farthest point from the start, simplify halves.
    let far = (1..points.len())
        .max_by(|&a, &b| {
            (points[a] - points[0])
                .norm()
                .total_cmp(&(points[b] - points[0]).norm())
        })
        .unwrap_or(1);
    let mut out = Vec::new();
    rdp(&points[..=far], tolerance, &mut out);
    out.pop();
    let mut tail: Vec<Point> = points[far..].to_vec();
    tail.push(points[0]);
    rdp(&tail, tolerance, &mut out);
    out.pop();
    out
}

/// Which pixels of a mask are the part.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PartColour {
    /// White on black; black on white where white runs all round the
    /// border. Where both colours touch the border the image does not
    /// say, and the white pixels are taken (with a warning).
    #[default]
    Auto,
    /// The white (or opaque) pixels.
    White,
    /// The black (or transparent) pixels.
    Black,
}

/// Which pixels of a mask were read as the part: what `--part auto`
/// decided, for the plan's JSON and table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PartPixels {
    /// The white pixels of a mask without transparency.
    White,
    /// Its black pixels.
    Black,
    /// The opaque pixels of a mask with a transparent background.
    Opaque,
    /// Its transparent pixels.
    Transparent,
}

impl PartPixels {
    /// The name the plan's JSON gives.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::White => "white",
            Self::Black => "black",
            Self::Opaque => "opaque",
            Self::Transparent => "transparent",
        }
    }
}

/// How to read a mask image.
#[derive(Debug, Clone, Copy, Default)]
pub struct MaskReading {
    /// Which pixels are the part.
    pub colour: PartColour,
    /// Read a part with holes as its outline, the holes filled (else such
    /// a part is refused). The plate planned is then heavier than the
    /// part and its holes are material: no tip is put into one (every
    /// model here knows plates without holes only).
    pub fill_holes: bool,
    /// Split a grey or colour image into black and white at this level
    /// first (else an image that is not black and white is refused).
    pub threshold: Option<Threshold>,
}

/// Where a grey or colour image splits into black and white.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threshold {
    /// Pixels brighter than this grey level (0-254) are white.
    Level(u8),
    /// The level that best splits the image's grey levels into two
    /// groups (Otsu's: the least spread within each), from its histogram.
    Otsu,
}

impl std::str::FromStr for Threshold {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if s.eq_ignore_ascii_case("otsu") {
            return Ok(Self::Otsu);
        }
        match s.parse::<u8>() {
            Ok(level) if level < 255 => Ok(Self::Level(level)),
            _ => Err(format!(
                "{s:?}: give a grey level 0-254 (pixels brighter are white) or \"otsu\""
            )),
        }
    }
}

/// A part read from a mask image.
#[derive(Debug, Clone)]
pub struct ReadPart {
    /// The part.
    pub part: Part,
    /// Which pixels were read as the part.
    pub pixels: PartPixels,
    /// Holes filled ([`MaskReading::fill_holes`]).
    pub holes_filled: usize,
    /// The image's width and height, px.
    pub size_px: (u32, u32),
    /// The grey level the image was split at ([`MaskReading::threshold`]).
    pub threshold: Option<u8>,
}

/// Loads a part from a top-view mask (PNG, TIFF, BMP or PNM) of any size at `mm_per_px`
/// millimetres per pixel: black and white (within 16 grey levels, or
/// split at `reading.threshold`), the
/// part white on black (it may touch the image's edge: a tight crop), or
/// black on white where white runs all round the border, or the opaque
/// pixels of an image with a transparent background; `reading.colour`
/// says which where the image does not. Specks (pieces and holes under
/// 1 % of the part's area) are ignored with a warning.
///
/// A traced contour runs through the centres of the boundary pixels, half
/// a pixel inside the true edge (1 mm a side at 2 mm/px: too much for a
/// gripper opening). The mask is therefore traced at `k` times its size
/// (k = 4 while that stays under 16 M pixels), which leaves 1/(2k) px,
/// and the outline is simplified to within half an original pixel.
pub fn read_part(
    path: &Path,
    mm_per_px: Real,
    material: Material,
    reading: MaskReading,
) -> Result<ReadPart, LoadError> {
    let name = path.display().to_string();
    if !(mm_per_px.is_finite() && mm_per_px > 0.0) {
        return Err(LoadError::BadScale {
            path: name,
            mm_per_px,
        });
    }
    let bytes = read_capped(path, MAX_FILE_BYTES)?;
    read_part_from_bytes(name, &bytes, mm_per_px, material, reading)
}

/// [`read_part`] of a file's bytes, `name` naming it in errors.
pub fn read_part_from_bytes(
    name: String,
    bytes: &[u8],
    mm_per_px: Real,
    material: Material,
    reading: MaskReading,
) -> Result<ReadPart, LoadError> {
    if !(mm_per_px.is_finite() && mm_per_px > 0.0) {
        return Err(LoadError::BadScale {
            path: name,
            mm_per_px,
        });
    }
    let image = decode_bounded(&name, bytes)?;
    // A transparent background marks the part by its alpha; otherwise
    // `part_from_grey` tells a white part on black from a black one on
    // white.
    let rgba = image.to_rgba8();
    let alpha = image.color().has_alpha() && rgba.pixels().any(|p| p.0[3] < 255);
    let mut grey = if alpha {
        image::GrayImage::from_fn(rgba.width(), rgba.height(), |x, y| {
            image::Luma([rgba.get_pixel(x, y).0[3]])
        })
    } else {
        label_image_as_mask(&name, &image).unwrap_or_else(|| image.to_luma8())
    };
    let threshold = reading.threshold.map(|t| {
        let level = match t {
            Threshold::Level(level) => level,
            Threshold::Otsu => imageproc::contrast::otsu_level(&grey),
        };
        imageproc::contrast::threshold_mut(
            &mut grey,
            level,
            imageproc::contrast::ThresholdType::Binary,
        );
        tracing::info!("{name}: split into black and white at grey level {level}");
        level
    });
    let (part, black, holes_filled) = part_from_grey(
        name,
        &grey,
        mm_per_px,
        material,
        reading.colour,
        reading.fill_holes,
    )?;
    let pixels = match (alpha, black) {
        (false, false) => PartPixels::White,
        (false, true) => PartPixels::Black,
        (true, false) => PartPixels::Opaque,
        (true, true) => PartPixels::Transparent,
    };
    Ok(ReadPart {
        part,
        pixels,
        holes_filled,
        size_px: grey.dimensions(),
        threshold,
    })
}

/// [`read_part`] of a black and white mask without holes: the part and
/// which pixels were read as it.
pub fn part_from_image(
    path: &Path,
    mm_per_px: Real,
    material: Material,
    colour: PartColour,
) -> Result<(Part, PartPixels), LoadError> {
    let reading = MaskReading {
        colour,
        ..MaskReading::default()
    };
    let read = read_part(path, mm_per_px, material, reading)?;
    Ok((read.part, read.pixels))
}

/// A segmentation tool's label image: 0 and one small value (1, say),
/// 8 or 16 bits deep, which reads as all black ("the mask is empty"). Its
/// labelled pixels are the part. Two mid-grey levels are still refused as
/// not binary: grey may mean something the loader cannot know.
fn label_image_as_mask(name: &str, image: &image::DynamicImage) -> Option<image::GrayImage> {
    // Grey images only (a colour one is no tool's labels), read in place:
    // a 24-megapixel mask costs a pass or two, no copy.
    fn mask<T: Copy + Ord + Into<u32>>(raw: &[T], black: u32) -> Option<(u32, Vec<u8>)> {
        let label = *raw.iter().max()?;
        let is_label = |v: T| v == label;
        let labelled = (1..=black).contains(&label.into())
            && raw.iter().all(|&v| is_label(v) || v.into() == 0);
        labelled.then(|| {
            let pixels = raw
                .iter()
                .map(|&v| if is_label(v) { 255 } else { 0 })
                .collect();
            (label.into(), pixels)
        })
    }
    let black = u32::from(BINARY_TOLERANCE);
    let (label, pixels) = match image {
        image::DynamicImage::ImageLuma8(g) => mask(g.as_raw(), black)?,
        image::DynamicImage::ImageLuma16(g) => mask(g.as_raw(), black * 257)?,
        _ => return None,
    };
    tracing::warn!("{name}: pixels of 0 and {label} only: read as a label image, {label} the part");
    image::GrayImage::from_raw(image.width(), image.height(), pixels)
}

/// A part from an object mask as it travels on the bus: what the
/// simulator twins simulate when they stand in for a learned stage.
pub fn part_from_mask(
    mask: &graspline_proto::BinaryMask,
    m_per_px: Real,
    physics: PhysicalParams,
) -> Result<Part, LoadError> {
    let grey = image::GrayImage::from_fn(mask.width(), mask.height(), |u, v| {
        image::Luma([if mask.get(u, v) { 255 } else { 0 }])
    });
    let (mut part, _, _) = part_from_grey(
        "object image".into(),
        &grey,
        m_per_px * 1000.0,
        physics.material,
        PartColour::White,
        false,
    )?;
    part.physics = physics;
    Ok(part)
}

/// The part, whether its pixels were the black ones, and how many holes
/// were filled (`fill_holes`; else a hole is refused).
fn part_from_grey(
    name: String,
    grey: &image::GrayImage,
    mm_per_px: Real,
    material: Material,
    colour: PartColour,
    fill_holes: bool,
) -> Result<(Part, bool, usize), LoadError> {
    if !(mm_per_px.is_finite() && mm_per_px > 0.0) {
        return Err(LoadError::BadScale {
            path: name,
            mm_per_px,
        });
    }
    let soft = soft_edge_pixels(grey).map_err(|(count, x, y, value)| LoadError::NotBinary {
        path: name.clone(),
        count,
        x,
        y,
        value,
    })?;
    if soft > 0 {
        tracing::info!("{name}: {soft} soft-edge pixel(s) read at mid-grey");
    }
    let (w, h) = grey.dimensions();
    if w == 0 || h == 0 {
        return Err(LoadError::Empty { path: name });
    }
    let white_at = |x: u32, y: u32| grey.get_pixel(x, y).0[0] >= 128;
    let invert = match colour {
        PartColour::White => false,
        PartColour::Black => true,
        PartColour::Auto => {
            // A black part on a white sheet shows white all round the
            // border. A white part cropped tightly owns some of its border
            // (a cropped rectangle all of it): taking the border's majority
            // colour for the background would read such a part inside out.
            let border = || {
                (0..w)
                    .flat_map(|x| [(x, 0), (x, h - 1)])
                    .chain((0..h).flat_map(|y| [(0, y), (w - 1, y)]))
            };
            let border_white = border().all(|(x, y)| white_at(x, y));
            if !border_white && border().any(|(x, y)| white_at(x, y)) {
                // A cropped white part, or a black one that reaches the
                // edge of a white sheet: only the user knows which.
                tracing::warn!(
                    "{name}: both colours touch the image's border; the white pixels are taken \
                     for the part (`graspline plan --part black` reads the black ones)"
                );
            }
            border_white && grey.enumerate_pixels().any(|(_, _, p)| p.0[0] < 128)
        }
    };
    let k = [4u32, 2, 1]
        .into_iter()
        .find(|k| (w * k + 2) as u64 * (h * k + 2) as u64 <= 16_000_000)
        .unwrap_or(1);
    // A background pixel all round: the tracer starts an outer border only
    // to the right of a background pixel, so a part touching the image's
    // edge would trace as a hole in nothing.
    let mut binary = image::GrayImage::from_fn(w * k + 2, h * k + 2, |x, y| {
        let inside = (1..=w * k).contains(&x) && (1..=h * k).contains(&y);
        let white = inside && white_at((x - 1) / k, (y - 1) / k) != invert;
        image::Luma([if white { 255 } else { 0 }])
    });
    separate_diagonal_contacts(&mut binary);
    let contours = find_contours::<i32>(&binary);
    let areas: Vec<Real> = contours.iter().map(|c| traced_area(&c.points)).collect();
    let largest = contours
        .iter()
        .zip(&areas)
        .filter(|(c, _)| c.border_type == BorderType::Outer)
        .map(|(_, &a)| a)
        .fold(0.0, Real::max);
    // Specks (a stray pixel, a rasterised corner that hung on by a
    // diagonal) are not parts or holes a gripper feels.
    let (specks, kept): (Vec<_>, Vec<_>) = contours
        .iter()
        .zip(&areas)
        .partition(|&(_, &a)| a < SPECK_SHARE * largest);
    if !specks.is_empty() {
        tracing::warn!(
            "{name}: ignored {} speck(s) under {:.0} % of the part's area",
            specks.len(),
            SPECK_SHARE * 100.0
        );
    }
    let outers: Vec<_> = kept
        .iter()
        .filter(|(c, _)| c.border_type == BorderType::Outer)
        .map(|(c, _)| *c)
        .collect();
    match outers.len() {
        0 => return Err(LoadError::Empty { path: name }),
        1 => {}
        n => {
            return Err(LoadError::SeveralParts {
                path: name,
                count: n,
            });
        }
    }
    let holes = kept
        .iter()
        .filter(|(c, _)| c.border_type == BorderType::Hole)
        .count();
    if holes > 0 && !fill_holes {
        return Err(LoadError::Shape {
            path: name,
            error: ShapeError::Holed(holes),
        });
    }
    let traced: Vec<Point> = outers[0]
        .points
        .iter()
        .map(|p| Point::new(p.x as Real, p.y as Real))
        .collect();
    // Traced pixel (i, j) of the padded k-times image has its centre at
    // ((i - 1 + 0.5) / k) original pixels, that times the scale in metres.
    let scale = mm_per_px / 1000.0 / k as Real;
    let outline: Vec<Point> = simplify(&traced, 0.5 * k as Real)
        .into_iter()
        .map(|p| Point::new((p.x - 0.5) * scale, (p.y - 0.5) * scale))
        .collect();
    let polygon = Polygon::new(outline, &ShapeLimits::default()).map_err(|error| match error {
        ShapeError::TooLarge { .. } | ShapeError::TooSmall { .. } => {
            let (lo, hi) = bounds(&traced);
            // The traced outline runs through boundary pixel centres, at
            // k times the image's size.
            let px = |from: Real, to: Real| ((to - from + 1.0) / k as Real).round() as u32;
            LoadError::OutOfScale {
                path: name,
                error,
                mm_per_px,
                width_px: px(lo.x, hi.x),
                height_px: px(lo.y, hi.y),
            }
        }
        error => LoadError::Shape { path: name, error },
    })?;
    Ok((
        Part {
            family: None,
            polygon,
            physics: PhysicalParams::preset(material),
        },
        invert,
        holes,
    ))
}

/// Pieces and holes under this share of the part's area are specks.
const SPECK_SHARE: Real = 0.01;

/// Clears one pixel of every 2 x 2 window whose white pixels touch only
/// at a corner. The tracer follows 8-connected regions, so an outline
/// would pass twice through such a corner and touch itself (a
/// rasterised triangle's tip hangs on by one); cleared, the pieces are
/// separate and the outline simple. Clearing can make a new such window
/// beside the old one, hence the passes until none is left.
fn separate_diagonal_contacts(binary: &mut image::GrayImage) {
    let (w, h) = binary.dimensions();
    let white = |b: &image::GrayImage, x: u32, y: u32| b.get_pixel(x, y).0[0] != 0;
    loop {
        let mut cleared = false;
        for y in 0..h.saturating_sub(1) {
            for x in 0..w.saturating_sub(1) {
                let [a, b, c, d] = [
                    white(binary, x, y),
                    white(binary, x + 1, y),
                    white(binary, x, y + 1),
                    white(binary, x + 1, y + 1),
                ];
                if a && d && !b && !c {
                    binary.put_pixel(x, y, image::Luma([0]));
                    cleared = true;
                } else if b && c && !a && !d {
                    binary.put_pixel(x + 1, y, image::Luma([0]));
                    cleared = true;
                }
            }
        }
        if !cleared {
            return;
        }
    }
}

/// Area enclosed by a traced border (pixel centres), px^2.
fn traced_area(points: &[imageproc::point::Point<i32>]) -> Real {
    let n = points.len();
    let twice: i64 = (0..n)
        .map(|i| {
            let (p, q) = (points[i], points[(i + 1) % n]);
            i64::from(p.x) * i64::from(q.y) - i64::from(q.x) * i64::from(p.y)
        })
        .sum();
    twice.unsigned_abs() as Real / 2.0
}

/// A polygon file: `{"points_mm": [[x, y], ...]}`, any orientation.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PolygonFile {
    points_mm: Vec<[Real; 2]>,
}

/// Loads a part from a polygon JSON file (see [`PolygonFile`]'s format:
/// `{"points_mm": [[x, y], ...]}`).
pub fn part_from_json(path: &Path, material: Material) -> Result<Part, LoadError> {
    let text = read_capped(path, MAX_POLYGON_FILE_BYTES)?;
    part_from_json_bytes(path.display().to_string(), &text, material)
}

/// [`part_from_json`] of a file's bytes, `name` naming it in errors.
pub fn part_from_json_bytes(
    name: String,
    text: &[u8],
    material: Material,
) -> Result<Part, LoadError> {
    let file: PolygonFile = serde_json::from_slice(text).map_err(|e| LoadError::Json {
        path: name.clone(),
        reason: e.to_string(),
    })?;
    let points = file
        .points_mm
        .iter()
        .map(|&[x, y]| Point::new(x / 1000.0, y / 1000.0))
        .collect();
    let polygon = Polygon::new(points, &ShapeLimits::default())
        .map_err(|error| LoadError::Shape { path: name, error })?;
    Ok(Part {
        family: None,
        polygon,
        physics: PhysicalParams::preset(material),
    })
}
