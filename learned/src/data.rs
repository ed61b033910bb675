//! Training data: KITTI sweeps cut into the pieces the codec codes (voxel grid anchored at the
//! sweep's bounding-box minimum, as `pct::codec` does, then `pct::learned::split::split` down to
//! the decoder's point count), each with its precomputed kNN graph.

use pct::learned::graph::{knn, Graph};
use pct::learned::split::split;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One training piece: centred points (f32) and their graph.
pub struct Piece {
    pub points: Vec<[f32; 3]>,
    pub graph: Graph,
}

/// One piece of a sweep for evaluation: points relative to the piece's voxel minimum, and that
/// minimum relative to the sweep origin (f64, so the sweep can be reassembled exactly).
pub struct SweepPiece {
    pub offset: [f64; 3],
    pub points: Vec<[f32; 3]>,
}

/// The `.bin` files of a directory, sorted by name (the order fixes what "first N sweeps" means).
pub fn sweep_files(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "bin"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!("{}: no .bin sweeps", dir.display()));
    }
    Ok(files)
}

/// Reads one KITTI sweep's positions.
pub fn read_sweep(path: &Path) -> Result<Vec<[f64; 3]>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut cloud = pct::formats::kitti::read(&bytes, &pct::Budget::new(pct::Limits::default()))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    cloud.drop_non_finite();
    Ok(cloud.positions)
}

/// Cuts a sweep into voxels of `voxel` metres (grid anchored at the bounding-box minimum) and
/// splits each voxel to at most `max_points` points. Pieces come in voxel order (x, y, z index),
/// then split order.
pub fn sweep_pieces(positions: &[[f64; 3]], voxel: [f64; 3], max_points: usize) -> Vec<SweepPiece> {
    let Some(lo) = positions.iter().copied().reduce(|a, b| std::array::from_fn(|k| a[k].min(b[k]))) else {
        return Vec::new();
    };
    let mut voxels: BTreeMap<[i64; 3], Vec<usize>> = BTreeMap::new();
    for (i, p) in positions.iter().enumerate() {
        let key = std::array::from_fn(|k| ((p[k] - lo[k]) / voxel[k]).floor() as i64);
        voxels.entry(key).or_default().push(i);
    }
    let size = voxel.map(|v| v as f32);
    let mut out = Vec::new();
    for (key, members) in voxels {
        let vmin: [f64; 3] = std::array::from_fn(|k| lo[k] + key[k] as f64 * voxel[k]);
        let local: Vec<[f32; 3]> =
            members.iter().map(|&i| std::array::from_fn(|k| (positions[i][k] - vmin[k]) as f32)).collect();
        for piece in split(&local, [0.0; 3], size, max_points) {
            let offset = std::array::from_fn(|k| vmin[k] - lo[k]);
            let points = piece.indices.iter().map(|&i| local[i]).collect();
            out.push(SweepPiece { offset, points });
        }
    }
    out
}

/// Centres a piece (f64 mean, like `Model::normalize`) and builds its graph.
pub fn training_piece(points: &[[f32; 3]], k_max: usize) -> Piece {
    let n = points.len().max(1) as f64;
    let c: [f32; 3] = std::array::from_fn(|k| (points.iter().map(|p| p[k] as f64).sum::<f64>() / n) as f32);
    let centred: Vec<[f32; 3]> = points.iter().map(|p| [p[0] - c[0], p[1] - c[1], p[2] - c[2]]).collect();
    let graph = knn(&centred, k_max);
    Piece { points: centred, graph }
}

/// The voxel the codec uses at precision `step` for a requested `voxel`: each axis a whole
/// number of steps, `round(v / step) * step` (`pct::codec::encode` rounds `voxel_size / step` to
/// whole cells), so a merged copy is cut into the voxels the encoder will offer the model.
pub fn codec_voxel(voxel: [f64; 3], step: f64) -> [f64; 3] {
    voxel.map(|v| (v / step).round().max(1.0) * step)
}

/// The copies of one sweep that training (and validation) sees, each with the voxel to cut it
/// with. Without `merge_steps`: the raw points and `voxel`, untouched. With them: one copy per
/// step, `pct::codec::merged_positions(positions, step)` (what `pct-enc --merge-duplicates`
/// keeps: one point per occupied cell, at the cell's mean) with [`codec_voxel`]`(voxel, step)`,
/// because a model used with merging only ever sees merged voxels, which are far sparser and
/// more regular than raw sweeps.
pub fn sweep_copies(positions: Vec<[f64; 3]>, voxel: [f64; 3], merge_steps: &[f64]) -> Vec<(Vec<[f64; 3]>, [f64; 3])> {
    if merge_steps.is_empty() {
        return vec![(positions, voxel)];
    }
    merge_steps.iter().map(|&s| (pct::codec::merged_positions(&positions, s), codec_voxel(voxel, s))).collect()
}

/// Loads the training pieces of the first `max_sweeps` sweeps of `dir` with at least
/// `min_points` points; with `merge_steps`, every sweep once per step as [`sweep_copies`] makes
/// it (an empty slice loads the raw sweeps, as before merging existed).
pub fn load_training(
    dir: &Path,
    max_sweeps: usize,
    voxel: [f64; 3],
    max_points: usize,
    min_points: usize,
    k_max: usize,
    merge_steps: &[f64],
) -> Result<Vec<Piece>, String> {
    let mut out = Vec::new();
    for path in sweep_files(dir)?.into_iter().take(max_sweeps) {
        for (positions, voxel) in sweep_copies(read_sweep(&path)?, voxel, merge_steps) {
            for p in sweep_pieces(&positions, voxel, max_points) {
                if p.points.len() >= min_points {
                    out.push(training_piece(&p.points, k_max));
                }
            }
        }
    }
    Ok(out)
}

/// A set of validation sweeps evaluated with one voxel size.
#[derive(Debug, Clone, PartialEq)]
pub struct ValSet {
    pub files: Vec<PathBuf>,
    pub voxel: [f64; 3],
    /// The merge step of this copy (None: the raw sweeps).
    pub merge_step: Option<f64>,
}

/// The validation sets for `files`: without `merge_steps` the files themselves with `voxel`.
/// With them, per step, the merged copy of every file written as a KITTI `.bin` under
/// `dir/s<step>/` (same file names) with that step's [`codec_voxel`]. The evaluation path
/// (`crate::eval`) reads sweeps from files, so the merged copies are materialised once rather
/// than re-implementing it; KITTI stores f32, so a merged point moves by at most f32 rounding
/// of its absolute coordinate (~5e-6 m at 80 m), negligible against the distortions measured.
pub fn validation_sets(
    files: &[PathBuf],
    voxel: [f64; 3],
    merge_steps: &[f64],
    dir: &Path,
) -> Result<Vec<ValSet>, String> {
    if merge_steps.is_empty() {
        return Ok(vec![ValSet { files: files.to_vec(), voxel, merge_step: None }]);
    }
    let mut raw = Vec::with_capacity(files.len());
    for path in files {
        raw.push(read_sweep(path)?);
    }
    let mut sets = Vec::with_capacity(merge_steps.len());
    for &step in merge_steps {
        let sub = dir.join(format!("s{step}"));
        std::fs::create_dir_all(&sub).map_err(|e| format!("{}: {e}", sub.display()))?;
        let mut out = Vec::with_capacity(files.len());
        for (path, positions) in files.iter().zip(&raw) {
            let name = path.file_name().ok_or_else(|| format!("{}: no file name", path.display()))?;
            let target = sub.join(name);
            let cloud =
                pct::PointCloud { positions: pct::codec::merged_positions(positions, step), ..Default::default() };
            let mut bytes = Vec::new();
            pct::formats::kitti::write(&cloud, &mut bytes).map_err(|e| format!("{}: {e}", target.display()))?;
            std::fs::write(&target, bytes).map_err(|e| format!("{}: {e}", target.display()))?;
            out.push(target);
        }
        sets.push(ValSet { files: out, voxel: codec_voxel(voxel, step), merge_step: Some(step) });
    }
    Ok(sets)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pct::learned::SplitMix64;

    /// A scratch directory holding one synthetic KITTI sweep with many near-duplicate points
    /// (clusters of 4 within 2 cm), spread over several 1 x 1 x 10 m voxels.
    fn synthetic_sweep_dir(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("pct-learned-data-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("mkdir");
        let mut rng = SplitMix64(7);
        let mut positions = Vec::new();
        for _ in 0..600 {
            let c = [3.0 * rng.next_f32() as f64, 3.0 * rng.next_f32() as f64, 2.0 * rng.next_f32() as f64];
            for _ in 0..4 {
                positions.push(std::array::from_fn(|k| c[k] + 0.02 * rng.next_f32() as f64));
            }
        }
        let cloud = pct::PointCloud { positions, ..Default::default() };
        let mut bytes = Vec::new();
        pct::formats::kitti::write(&cloud, &mut bytes).expect("write");
        std::fs::write(dir.join("000000.bin"), bytes).expect("write sweep");
        dir
    }

    #[test]
    fn codec_voxel_rounds_to_whole_steps() {
        // 10 / 0.15 = 66.7 rounds to 67 cells: 10.05 m, as `pct::codec::encode` sizes it.
        for (step, want) in [(0.15, [1.05, 1.05, 10.05]), (0.2, [1.0, 1.0, 10.0]), (0.3, [0.9, 0.9, 9.9])] {
            let v = codec_voxel([1.0, 1.0, 10.0], step);
            assert!(v.iter().zip(want).all(|(got, want)| (got - want).abs() < 1e-12), "{step}: {v:?}");
        }
    }

    #[test]
    fn merged_loading_has_fewer_points_and_no_steps_is_unchanged() {
        let dir = synthetic_sweep_dir("load");
        let voxel = [1.0, 1.0, 10.0];
        let total = |p: &[Piece]| p.iter().map(|p| p.points.len()).sum::<usize>();
        // No merge steps: exactly the pieces of the raw sweep, in order.
        let raw = load_training(&dir, usize::MAX, voxel, 128, 8, 16, &[]).expect("raw");
        let positions = read_sweep(&dir.join("000000.bin")).expect("read");
        let expected: Vec<Vec<[f32; 3]>> = sweep_pieces(&positions, voxel, 128)
            .into_iter()
            .filter(|p| p.points.len() >= 8)
            .map(|p| training_piece(&p.points, 16).points)
            .collect();
        assert!(!raw.is_empty());
        assert_eq!(raw.iter().map(|p| p.points.clone()).collect::<Vec<_>>(), expected);
        // Merged: one copy per step, each with fewer points than the raw sweep.
        for step in [0.15, 0.2, 0.3] {
            let merged = load_training(&dir, usize::MAX, voxel, 128, 1, 16, &[step]).expect("merged");
            assert!(!merged.is_empty());
            assert!(total(&merged) < total(&raw) / 2, "step {step}: {} vs {}", total(&merged), total(&raw));
            assert_eq!(total(&merged), pct::codec::merged_positions(&positions, step).len());
        }
        let both = load_training(&dir, usize::MAX, voxel, 128, 1, 16, &[0.15, 0.3]).expect("two steps");
        let one = |s: f64| total(&load_training(&dir, usize::MAX, voxel, 128, 1, 16, &[s]).expect("one"));
        assert_eq!(total(&both), one(0.15) + one(0.3));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn validation_sets_write_merged_copies() {
        let dir = synthetic_sweep_dir("val");
        let files = sweep_files(&dir).expect("files");
        let plain = validation_sets(&files, [1.0, 1.0, 10.0], &[], &dir.join("merged")).expect("plain");
        assert_eq!(plain, vec![ValSet { files: files.clone(), voxel: [1.0, 1.0, 10.0], merge_step: None }]);
        assert!(!dir.join("merged").exists());
        let sets = validation_sets(&files, [1.0, 1.0, 10.0], &[0.15, 0.3], &dir.join("merged")).expect("merged");
        let raw = read_sweep(&files[0]).expect("read");
        assert_eq!(sets.len(), 2);
        for (set, step) in sets.iter().zip([0.15, 0.3]) {
            assert_eq!(set.merge_step, Some(step));
            assert_eq!(set.voxel, codec_voxel([1.0, 1.0, 10.0], step));
            let back = read_sweep(&set.files[0]).expect("read merged");
            let want = pct::codec::merged_positions(&raw, step);
            assert_eq!(back.len(), want.len());
            assert!(back.iter().zip(&want).all(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-5)));
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
