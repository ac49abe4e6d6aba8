//! Bit-packed collision counting for the search. The object patch is one
//! `u64` per row; the ELM's tip images are evaluated once, when the model
//! is loaded (or read from a cache of earlier runs), on a lattice of
//! (b, theta), and each image is split into its two tips. A tip is then indexed by its inner face's distance r from the
//! candidate and its outward direction phi in [0, 2 pi): the gripper
//! (b, theta, t) has its tips at (b/2 + t, theta) and (b/2 - t, theta + pi),
//! so a translated gripper is scored exactly in t (to the lattice's 0.5 mm
//! of r) with no sub-pixel resampling of the patch. One objective
//! evaluation is two table lookups and an AND + popcount per tip row
//! instead of a 400 x 2601 forward pass.

use std::path::{Path, PathBuf};

use graspline_geometry::math::Real;
use graspline_proto::BinaryMask;
use nalgebra::DMatrix;

use crate::elm::Elm;

/// Bumped whenever [`TipTable`]'s fields change, so that cached tables of
/// an older layout are not read.
const TABLE_FORMAT: u32 = 1;

/// Where cached tip tables go: `$GRASPLINE_CACHE` (empty: none), else
/// `$XDG_CACHE_HOME/graspline`, else `~/.cache/graspline`.
pub fn default_cache_dir() -> Option<PathBuf> {
    match std::env::var_os("GRASPLINE_CACHE") {
        Some(dir) if dir.is_empty() => None,
        Some(dir) => Some(PathBuf::from(dir)),
        None => std::env::var_os("XDG_CACHE_HOME")
            .filter(|d| !d.is_empty())
            .map(PathBuf::from)
            .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache")))
            .map(|d| d.join("graspline")),
    }
}

/// Largest patch side that fits a row in one word.
pub const MAX_SIDE: u32 = 64;

/// Why a patch cannot be searched.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatchError {
    /// Not the size the model was trained for.
    #[error("patch is {width} x {height} px, the Lowering model expects {side} x {side}")]
    Size {
        /// Found width.
        width: u32,
        /// Found height.
        height: u32,
        /// Expected side.
        side: u32,
    },
    /// No object pixel at all: the candidate cannot be on the object.
    #[error("the patch holds no object pixel")]
    Empty,
    /// Non-finite or non-positive scale.
    #[error("metres per pixel {0} is not a positive number")]
    Scale(Real),
}

/// Checks a patch before it is searched (the same rules for every
/// implementation, so learned and exact stages refuse the same inputs).
pub fn check_patch(patch: &BinaryMask, side: u32, m_per_px: Real) -> Result<(), PatchError> {
    if patch.width() != side || patch.height() != side {
        return Err(PatchError::Size {
            width: patch.width(),
            height: patch.height(),
            side,
        });
    }
    if !(m_per_px.is_finite() && m_per_px > 0.0) {
        return Err(PatchError::Scale(m_per_px));
    }
    if patch.count_ones() == 0 {
        return Err(PatchError::Empty);
    }
    Ok(())
}

/// The object patch, rows packed: bit u of row v is pixel (u, v).
#[derive(Debug, Clone)]
pub struct ObjectBits {
    rows: Vec<u64>,
}

impl ObjectBits {
    /// Packs `patch` (side at most [`MAX_SIDE`]).
    pub fn new(patch: &BinaryMask) -> Self {
        let side = patch.width().min(MAX_SIDE);
        let rows = (0..patch.height().min(MAX_SIDE))
            .map(|v| {
                (0..side)
                    .filter(|&u| patch.get(u, v))
                    .fold(0u64, |r, u| r | 1 << u)
            })
            .collect();
        Self { rows }
    }

    /// Object pixels under `tip`.
    pub fn overlap(&self, tip: &TipBits<'_>) -> u32 {
        tip.rows
            .iter()
            .zip(&self.rows[tip.first.min(self.rows.len())..])
            .map(|(&t, &o)| (t & o).count_ones())
            .sum()
    }
}

/// One tip image: its non-empty rows from `first` on.
#[derive(Debug, Clone, Copy)]
pub struct TipBits<'a> {
    first: usize,
    rows: &'a [u64],
}

/// A batch of (b, theta) to tip-image outputs (pixels x poses).
pub type TipSource<'a> = dyn Fn(&[(Real, Real)]) -> DMatrix<f32> + Sync + 'a;

/// The ELM's tips at every lattice point (r, phi), packed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TipTable {
    /// Lattice step of the inner-face distance r, m (half the b step).
    pub r_step_m: Real,
    /// Lattice step of the direction phi over [0, 2 pi), rad.
    pub phi_step_rad: Real,
    n_r: usize,
    n_phi: usize,
    side: usize,
    /// Per tip: (first non-empty row, number of rows, offset in `rows`).
    spans: Vec<(u16, u16, u32)>,
    rows: Vec<u64>,
}

impl TipTable {
    /// Default lattice: b every 1 mm (r every 0.5 mm, a quarter pixel),
    /// theta every degree (under half a pixel at the tips' outer corners).
    pub const B_STEP_M: Real = 0.001;
    /// See [`Self::B_STEP_M`].
    pub const THETA_STEP_DEG: Real = 1.0;

    /// Evaluates `elm` over its whole trained range of b, in batches (one
    /// matrix product each, on every core).
    pub fn build(elm: &Elm, b_step_m: Real, theta_step_deg: Real) -> Self {
        Self::build_with(
            elm.patch.side_px,
            elm.b_max_m,
            b_step_m,
            theta_step_deg,
            &|poses| elm.forward_batch(poses),
        )
    }

    /// The table of any tip-image source: `images` maps a batch of
    /// (b, theta) to outputs (pixels x poses, set above 0.5). With exact
    /// renderings it isolates the search's own error from the ELM's.
    pub fn build_with(
        side_px: u32,
        b_max_m: Real,
        b_step_m: Real,
        theta_step_deg: Real,
        images: &TipSource<'_>,
    ) -> Self {
        let side = side_px.min(MAX_SIDE) as usize;
        let n_r = (b_max_m / b_step_m).round() as usize + 1;
        let n_half = (180.0 / theta_step_deg).round().max(1.0) as usize;
        let theta_step_rad = std::f32::consts::PI / n_half as Real;
        let poses: Vec<(Real, Real)> = (0..n_r * n_half)
            .map(|k| {
                (
                    ((k / n_half) as Real * b_step_m).min(b_max_m),
                    (k % n_half) as Real * theta_step_rad,
                )
            })
            .collect();
        // Each (b, theta) image gives the tip at (b/2, theta) (pixels on the
        // +x side of the gripper frame) and the one at (b/2, theta + pi).
        let split = |chunk: &[(Real, Real)]| -> Vec<[Vec<u64>; 2]> {
            let out = images(chunk);
            let half = (side / 2) as Real;
            chunk
                .iter()
                .enumerate()
                .map(|(k, &(_, theta))| {
                    let (c, s) = (theta.cos(), theta.sin());
                    let col = out.column(k);
                    let mut tips = [vec![0u64; side], vec![0u64; side]];
                    for v in 0..side {
                        for u in 0..side {
                            if col[v * side + u] > 0.5 {
                                let x = c * (u as Real - half) + s * (v as Real - half);
                                if x >= -1e-4 {
                                    tips[0][v] |= 1 << u;
                                }
                                if x <= 1e-4 {
                                    tips[1][v] |= 1 << u;
                                }
                            }
                        }
                    }
                    tips
                })
                .collect()
        };
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let per = poses.len().div_ceil(threads).max(1);
        let images: Vec<[Vec<u64>; 2]> = std::thread::scope(|scope| {
            let jobs: Vec<_> = poses
                .chunks(per)
                .map(|part| {
                    scope.spawn(move || part.chunks(512).flat_map(split).collect::<Vec<_>>())
                })
                .collect();
            jobs.into_iter()
                .flat_map(|j| j.join().expect("a table worker does not panic"))
                .collect()
        });
        let n_phi = 2 * n_half;
        let mut spans = vec![(0u16, 0u16, 0u32); n_r * n_phi];
        let mut rows = Vec::new();
        for (k, pair) in images.iter().enumerate() {
            let (i, j) = (k / n_half, k % n_half);
            for (side_k, tip) in pair.iter().enumerate() {
                let first = tip.iter().position(|&w| w != 0).unwrap_or(0);
                let last = tip.iter().rposition(|&w| w != 0).map_or(first, |l| l + 1);
                spans[i * n_phi + j + side_k * n_half] =
                    (first as u16, (last - first) as u16, rows.len() as u32);
                rows.extend_from_slice(&tip[first..last]);
            }
        }
        Self {
            r_step_m: b_step_m / 2.0,
            phi_step_rad: theta_step_rad,
            n_r,
            n_phi,
            side,
            spans,
            rows,
        }
    }

    /// The default lattice of [`Self::B_STEP_M`] and [`Self::THETA_STEP_DEG`].
    pub fn for_elm(elm: &Elm) -> Self {
        Self::build(elm, Self::B_STEP_M, Self::THETA_STEP_DEG)
    }

    /// [`Self::for_elm`], kept in `cache` between runs. Building takes 2 s
    /// of both cores (21,780 ELM images), which every Lowering process
    /// paid at start: most of `graspline plan`'s start-up, and the delay
    /// before a restarted or added instance serves. The file is named by
    /// the ELM's [`Elm::fingerprint`] and the lattice, so another model
    /// gets its own; one that does not read back whole is rebuilt and
    /// rewritten (through a temporary file and a rename, so processes
    /// starting together never read a half-written one). Without a cache
    /// directory, or where it cannot be written, the table is built.
    pub fn for_elm_cached(elm: &Elm, cache: Option<&Path>) -> Self {
        Self::build_cached(elm, Self::B_STEP_M, Self::THETA_STEP_DEG, cache)
    }

    /// The table of `elm`'s tips keeping `clearance_m` from the part: its
    /// own for the design gripper at none (the committed model's), else
    /// that of its guard ELM ([`Elm::for_guard`]), each
    /// kept in `cache`. Search it with `geometry.guarded(clearance_m)`
    /// and add 2C to the opening found.
    pub fn for_clearance(
        elm: &Elm,
        geometry: &graspline_geometry::GripperGeometry,
        clearance_m: Real,
        cache: Option<&Path>,
    ) -> Self {
        if clearance_m <= 0.0 && *geometry == graspline_geometry::GripperGeometry::default() {
            return Self::for_elm_cached(elm, cache);
        }
        Self::for_elm_cached(&elm.for_guard(geometry, clearance_m, cache), cache)
    }

    /// [`Self::build`], kept in `cache` (see [`Self::for_elm_cached`]).
    pub fn build_cached(
        elm: &Elm,
        b_step_m: Real,
        theta_step_deg: Real,
        cache: Option<&Path>,
    ) -> Self {
        let build = || Self::build(elm, b_step_m, theta_step_deg);
        let Some(dir) = cache else {
            return build();
        };
        let key = format!(
            "tip-table-v{TABLE_FORMAT}-{:08x}-{b_step_m}-{theta_step_deg}.postcard",
            elm.fingerprint(),
        );
        let path = dir.join(key);
        if let Some(table) = std::fs::read(&path)
            .ok()
            .and_then(|bytes| postcard::from_bytes::<Self>(&bytes).ok())
            .filter(|t| t.consistent())
        {
            return table;
        }
        let table = build();
        let tmp = dir.join(format!(".{}.{}", std::process::id(), TABLE_FORMAT));
        let written = std::fs::create_dir_all(dir)
            .and_then(|()| {
                let bytes = postcard::to_stdvec(&table).map_err(std::io::Error::other)?;
                std::fs::write(&tmp, bytes)
            })
            .and_then(|()| std::fs::rename(&tmp, &path));
        if let Err(e) = written {
            let _ = std::fs::remove_file(&tmp);
            tracing::debug!("tip table not cached in {}: {e}", dir.display());
        }
        table
    }

    /// Whether every span lies inside `rows` and the lattice is whole: a
    /// file that decodes but is not such a table is not used.
    fn consistent(&self) -> bool {
        self.spans.len() == self.n_r * self.n_phi
            && self.side <= MAX_SIDE as usize
            && self.spans.iter().all(|&(first, len, at)| {
                usize::from(first) + usize::from(len) <= self.side
                    && at as usize + usize::from(len) <= self.rows.len()
            })
    }

    /// Radii on the lattice (inner-face distances 0, step, ...).
    pub fn radii(&self) -> usize {
        self.n_r
    }

    /// The nearest lattice index of distance `r_m` (None beyond the table,
    /// where a tip lies off the patch), and of direction `phi_rad`.
    pub fn snap(&self, r_m: Real, phi_rad: Real) -> (Option<usize>, usize) {
        let i = (r_m / self.r_step_m).round().max(0.0) as usize;
        let turns = (phi_rad / self.phi_step_rad).round() as i64;
        (
            (i < self.n_r).then_some(i),
            turns.rem_euclid(self.n_phi as i64) as usize,
        )
    }

    /// The packed tip at lattice point (i, j); nothing beyond the table.
    pub fn tip(&self, i: Option<usize>, j: usize) -> TipBits<'_> {
        let Some(i) = i else {
            return TipBits {
                first: 0,
                rows: &[],
            };
        };
        let (first, len, at) = self.spans[i * self.n_phi + j];
        TipBits {
            first: first as usize,
            rows: &self.rows[at as usize..][..len as usize],
        }
    }

    /// The tips as a mask of the patch size.
    pub fn mask(&self, tips: &[TipBits<'_>]) -> BinaryMask {
        BinaryMask::from_fn(self.side as u32, self.side as u32, |u, v| {
            let v = v as usize;
            tips.iter().any(|t| {
                v >= t.first && v < t.first + t.rows.len() && t.rows[v - t.first] >> u & 1 == 1
            })
        })
        .expect("the patch side is a valid size")
    }

    /// Patch side in pixels.
    pub fn side(&self) -> u32 {
        self.side as u32
    }

    /// Bytes held by the packed images.
    pub fn bytes(&self) -> usize {
        self.rows.len() * 8 + self.spans.len() * 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::elm::ElmConfig;
    use crate::tip_image::PatchSpec;
    use graspline_geometry::GripperGeometry;

    fn tiny_table() -> (Elm, TipTable) {
        let config = ElmConfig {
            hidden: 120,
            b_step_m: 0.004,
            theta_step_deg: 6.0,
            ..ElmConfig::default()
        };
        let elm = Elm::train(
            &config,
            &GripperGeometry::default(),
            PatchSpec::default(),
            &|_| {},
        );
        let table = TipTable::build(&elm, 0.004, 6.0);
        (elm, table)
    }

    #[test]
    fn a_cached_table_reads_back_equal_and_a_damaged_one_is_rebuilt() {
        let (elm, built) = tiny_table();
        let dir = tempfile::tempdir().unwrap();
        let cached = |d: &Path| TipTable::build_cached(&elm, 0.004, 6.0, Some(d));
        assert_eq!(cached(dir.path()), built, "first: built and written");
        let files: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        assert_eq!(files.len(), 1, "one file, no temporary left: {files:?}");
        assert_eq!(cached(dir.path()), built, "then read back");
        // Another lattice is another file, not this one misread.
        let coarse = TipTable::build_cached(&elm, 0.008, 6.0, Some(dir.path()));
        assert_eq!(coarse, TipTable::build(&elm, 0.008, 6.0));
        assert_ne!(coarse, built);
        // Cut short, or with a span past its rows: rebuilt and rewritten.
        let bytes = std::fs::read(&files[0]).unwrap();
        std::fs::write(&files[0], &bytes[..bytes.len() / 2]).unwrap();
        assert_eq!(cached(dir.path()), built);
        assert_eq!(std::fs::read(&files[0]).unwrap(), bytes);
        let mut bad = built.clone();
        bad.spans[0] = (0, 1, bad.rows.len() as u32);
        std::fs::write(&files[0], postcard::to_stdvec(&bad).unwrap()).unwrap();
        assert_eq!(cached(dir.path()), built);
        // A directory that cannot be made: built all the same.
        let blocked = dir.path().join("file");
        std::fs::write(&blocked, b"").unwrap();
        assert_eq!(cached(&blocked.join("sub")), built);
    }

    #[test]
    fn the_two_tips_at_a_lattice_point_are_what_the_elm_predicts_there() {
        let (elm, table) = tiny_table();
        for (i, j) in [(0, 0), (5, 7), (20, 29), (13, 15)] {
            let (b, theta) = (i as Real * 0.004, j as Real * 6f32.to_radians());
            let mask = table.mask(&[table.tip(Some(i), j), table.tip(Some(i), j + 30)]);
            // Batched and single products may round differently in the
            // last bit; only outputs that close to the threshold may differ.
            for (k, &y) in elm.outputs(b, theta).iter().enumerate() {
                if (y - 0.5).abs() > 1e-4 {
                    assert_eq!(
                        mask.get(k as u32 % 51, k as u32 / 51),
                        y > 0.5,
                        "({i}, {j}) px {k}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_packed_overlap_counts_the_same_pixels_as_a_pixel_loop() {
        let (_, table) = tiny_table();
        let patch = BinaryMask::from_fn(51, 51, |u, v| (u * 7 + v * 3) % 5 == 0 || u > 40).unwrap();
        let bits = ObjectBits::new(&patch);
        for &(i, j) in &[(10, 3), (20, 41), (15, 0), (5, 59)] {
            let tip = table.tip(Some(i), j);
            let mask = table.mask(&[tip]);
            let slow = (0..51 * 51)
                .filter(|&k| mask.get(k % 51, k / 51) && patch.get(k % 51, k / 51))
                .count() as u32;
            assert!(mask.count_ones() > 0);
            assert_eq!(bits.overlap(&tip), slow, "{i} {j}");
        }
        assert_eq!(bits.overlap(&table.tip(None, 0)), 0);
    }

    #[test]
    fn bad_patches_are_refused_by_name() {
        let small = BinaryMask::new(31, 31).unwrap();
        assert!(matches!(
            check_patch(&small, 51, 0.002),
            Err(PatchError::Size { width: 31, .. })
        ));
        let empty = BinaryMask::new(51, 51).unwrap();
        assert_eq!(check_patch(&empty, 51, 0.002), Err(PatchError::Empty));
        let full = BinaryMask::from_fn(51, 51, |_, _| true).unwrap();
        assert_eq!(check_patch(&full, 51, -1.0), Err(PatchError::Scale(-1.0)));
        assert_eq!(check_patch(&full, 51, 0.002), Ok(()));
    }
}
