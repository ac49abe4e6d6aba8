//! Raster payloads. Both types check their size invariants on construction
//! *and* on decode (serde `try_from`), so a peer can never hand a stage a
//! buffer that disagrees with its own width and height.

use serde::{Deserialize, Serialize};

/// Why raster data was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// Width or height is zero or the pixel count overflows.
    #[error("image size {width} x {height} is empty or too large (at most {max} pixels a side)")]
    BadSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Largest accepted side.
        max: u32,
    },
    /// The data buffer does not hold exactly the pixels the size implies.
    #[error("image of {width} x {height} px needs {expected} data bytes, got {actual}")]
    WrongLength {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Bytes the size implies.
        expected: usize,
        /// Bytes present.
        actual: usize,
    },
}

/// Largest side accepted for any raster: big enough for any camera we expect
/// (a 4096 px mask at 0.1 mm/px covers 40 cm), small enough that a corrupt
/// header cannot ask for gigabytes.
pub const MAX_SIDE_PX: u32 = 4096;

fn check_size(width: u32, height: u32) -> Result<usize, ImageError> {
    if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
        return Err(ImageError::BadSize {
            width,
            height,
            max: MAX_SIDE_PX,
        });
    }
    Ok(width as usize * height as usize)
}

/// A binary image (object = 1), bit-packed row-major: pixel (u, v) is bit
/// `(v * width + u) % 8` (LSB first) of byte `(v * width + u) / 8`.
/// Bit-packing keeps a 128 x 128 mask at 2 KiB on the wire.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Eq)]
#[serde(try_from = "BinaryMaskWire")]
pub struct BinaryMask {
    width: u32,
    height: u32,
    #[serde(with = "serde_bytes")]
    bits: Vec<u8>,
}

#[derive(Deserialize)]
struct BinaryMaskWire {
    width: u32,
    height: u32,
    #[serde(with = "serde_bytes")]
    bits: Vec<u8>,
}

impl TryFrom<BinaryMaskWire> for BinaryMask {
    type Error = ImageError;
    fn try_from(w: BinaryMaskWire) -> Result<Self, ImageError> {
        BinaryMask::from_packed(w.width, w.height, w.bits).inspect_err(note_refusal)
    }
}

thread_local! {
    // postcard replaces a custom serde error with a fixed "Serde
    // Deserialization Error"; the codec reads the real reason back here.
    static LAST_REFUSAL: std::cell::RefCell<Option<ImageError>> = const { std::cell::RefCell::new(None) };
}

fn note_refusal(e: &ImageError) {
    LAST_REFUSAL.with(|r| *r.borrow_mut() = Some(e.clone()));
}

/// The image check that failed during the last decode on this thread.
pub(crate) fn take_refusal() -> Option<ImageError> {
    LAST_REFUSAL.with(|r| r.borrow_mut().take())
}

impl BinaryMask {
    /// An all-zero mask.
    pub fn new(width: u32, height: u32) -> Result<Self, ImageError> {
        let n = check_size(width, height)?;
        Ok(Self {
            width,
            height,
            bits: vec![0; n.div_ceil(8)],
        })
    }

    /// A mask from already packed bits (see the type doc for the layout).
    pub fn from_packed(width: u32, height: u32, bits: Vec<u8>) -> Result<Self, ImageError> {
        let n = check_size(width, height)?;
        if bits.len() != n.div_ceil(8) {
            return Err(ImageError::WrongLength {
                width,
                height,
                expected: n.div_ceil(8),
                actual: bits.len(),
            });
        }
        Ok(Self {
            width,
            height,
            bits,
        })
    }

    /// A mask from a predicate over pixel coordinates.
    pub fn from_fn(
        width: u32,
        height: u32,
        mut inside: impl FnMut(u32, u32) -> bool,
    ) -> Result<Self, ImageError> {
        let mut mask = Self::new(width, height)?;
        for v in 0..height {
            for u in 0..width {
                if inside(u, v) {
                    mask.set(u, v, true);
                }
            }
        }
        Ok(mask)
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The packed bits.
    pub fn packed(&self) -> &[u8] {
        &self.bits
    }

    /// Pixel (u, v); `false` outside the image.
    pub fn get(&self, u: u32, v: u32) -> bool {
        if u >= self.width || v >= self.height {
            return false;
        }
        let i = (v * self.width + u) as usize;
        self.bits[i / 8] & (1 << (i % 8)) != 0
    }

    /// Sets pixel (u, v). Panics outside the image: callers index their own
    /// mask, never one described by outside input.
    pub fn set(&mut self, u: u32, v: u32, value: bool) {
        assert!(
            u < self.width && v < self.height,
            "pixel ({u}, {v}) outside mask"
        );
        let i = (v * self.width + u) as usize;
        if value {
            self.bits[i / 8] |= 1 << (i % 8);
        } else {
            self.bits[i / 8] &= !(1 << (i % 8));
        }
    }

    /// The `side` x `side` window centred on pixel (u, v) (`side` odd;
    /// pixels outside this mask read as unset): the Lowering patch.
    pub fn crop_centred(&self, u: i64, v: i64, side: u32) -> Result<Self, ImageError> {
        let half = i64::from(side / 2);
        Self::from_fn(side, side, |x, y| {
            let (su, sv) = (u - half + i64::from(x), v - half + i64::from(y));
            su >= 0
                && sv >= 0
                && su <= i64::from(u32::MAX)
                && sv <= i64::from(u32::MAX)
                && self.get(su as u32, sv as u32)
        })
    }

    /// Number of set pixels.
    pub fn count_ones(&self) -> u32 {
        // A peer may send set padding bits past width*height: mask them off.
        let n = (self.width * self.height) as usize;
        let full = n / 8;
        let mut count: u32 = self.bits[..full].iter().map(|b| b.count_ones()).sum();
        if !n.is_multiple_of(8) {
            count += (self.bits[full] & ((1u8 << (n % 8)) - 1)).count_ones();
        }
        count
    }
}

/// A 2-channel 8-bit image, channel-major: the gripper plane (`width *
/// height` bytes) then the object plane. This is what the Closing and
/// Lifting models consume and produce.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq, Eq)]
#[serde(try_from = "TwoChannelWire")]
pub struct TwoChannelImage {
    width: u32,
    height: u32,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

#[derive(Deserialize)]
struct TwoChannelWire {
    width: u32,
    height: u32,
    #[serde(with = "serde_bytes")]
    data: Vec<u8>,
}

impl TryFrom<TwoChannelWire> for TwoChannelImage {
    type Error = ImageError;
    fn try_from(w: TwoChannelWire) -> Result<Self, ImageError> {
        TwoChannelImage::from_planes(w.width, w.height, w.data).inspect_err(note_refusal)
    }
}

impl TwoChannelImage {
    /// An all-zero image.
    pub fn new(width: u32, height: u32) -> Result<Self, ImageError> {
        let n = check_size(width, height)?;
        Ok(Self {
            width,
            height,
            data: vec![0; 2 * n],
        })
    }

    /// An image from both planes back to back (gripper, then object).
    pub fn from_planes(width: u32, height: u32, data: Vec<u8>) -> Result<Self, ImageError> {
        let n = check_size(width, height)?;
        if data.len() != 2 * n {
            return Err(ImageError::WrongLength {
                width,
                height,
                expected: 2 * n,
                actual: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The gripper plane, row-major.
    pub fn gripper(&self) -> &[u8] {
        &self.data[..self.data.len() / 2]
    }

    /// The object plane, row-major.
    pub fn object(&self) -> &[u8] {
        &self.data[self.data.len() / 2..]
    }

    /// Both planes, mutable (gripper, then object).
    pub fn planes_mut(&mut self) -> (&mut [u8], &mut [u8]) {
        let half = self.data.len() / 2;
        self.data.split_at_mut(half)
    }

    /// Both planes back to back.
    pub fn as_bytes(&self) -> &[u8] {
        &self.data
    }
}

/// JSON shape of an image as the recorder writes it: the postcard bytes
/// become one base64 string (`field`), so Foxglove and the `mcap` reader
/// see a compact, typed record.
fn image_schema(title: &str, field: &str, what: &str) -> schemars::Schema {
    let mut properties = serde_json::Map::new();
    properties.insert(
        "width".into(),
        serde_json::json!({"type": "integer", "minimum": 1}),
    );
    properties.insert(
        "height".into(),
        serde_json::json!({"type": "integer", "minimum": 1}),
    );
    properties.insert(
        field.into(),
        serde_json::json!({"type": "string", "contentEncoding": "base64", "description": what}),
    );
    schemars::Schema::from(
        serde_json::json!({
            "title": title,
            "type": "object",
            "properties": properties,
            "required": ["width", "height", field],
        })
        .as_object()
        .expect("an object literal")
        .clone(),
    )
}

impl schemars::JsonSchema for BinaryMask {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "BinaryMask".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        image_schema(
            "BinaryMask",
            "bits",
            "row-major bits, least significant bit first, packed across rows (ceil(width * height / 8) bytes)",
        )
    }
}

impl schemars::JsonSchema for TwoChannelImage {
    fn schema_name() -> std::borrow::Cow<'static, str> {
        "TwoChannelImage".into()
    }
    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        image_schema(
            "TwoChannelImage",
            "data",
            "two row-major u8 planes back to back: gripper, then object",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_bits_are_addressed_row_major_lsb_first() {
        let mut m = BinaryMask::new(3, 3).unwrap();
        m.set(1, 0, true);
        m.set(0, 1, true); // index 3
        assert_eq!(m.packed(), &[0b0000_1010, 0]);
        assert!(m.get(1, 0) && m.get(0, 1) && !m.get(2, 2));
        assert_eq!(m.count_ones(), 2);
    }

    #[test]
    fn a_centred_crop_reads_outside_pixels_as_unset() {
        let m = BinaryMask::from_fn(4, 4, |u, v| u == 0 && v == 0).unwrap();
        let c = m.crop_centred(0, 0, 3).unwrap();
        assert!(c.get(1, 1) && !c.get(0, 0) && c.count_ones() == 1);
    }

    #[test]
    fn padding_bits_do_not_count() {
        let m = BinaryMask::from_packed(3, 3, vec![0, 0xff]).unwrap();
        assert_eq!(m.count_ones(), 1);
        assert!(m.get(2, 2));
    }

    #[test]
    fn wrong_lengths_and_sizes_are_refused() {
        assert!(matches!(
            BinaryMask::from_packed(8, 8, vec![0; 7]),
            Err(ImageError::WrongLength {
                expected: 8,
                actual: 7,
                ..
            })
        ));
        assert!(matches!(
            TwoChannelImage::from_planes(0, 4, vec![]),
            Err(ImageError::BadSize { .. })
        ));
        assert!(TwoChannelImage::from_planes(2, 2, vec![0; 7]).is_err());
        assert!(BinaryMask::new(MAX_SIDE_PX + 1, 1).is_err());
    }
}
