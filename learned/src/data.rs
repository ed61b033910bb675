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

/// Loads the training pieces of the first `max_sweeps` sweeps of `dir` with at least
/// `min_points` points.
pub fn load_training(
    dir: &Path,
    max_sweeps: usize,
    voxel: [f64; 3],
    max_points: usize,
    min_points: usize,
    k_max: usize,
) -> Result<Vec<Piece>, String> {
    let mut out = Vec::new();
    for path in sweep_files(dir)?.into_iter().take(max_sweeps) {
        let positions = read_sweep(&path)?;
        for p in sweep_pieces(&positions, voxel, max_points) {
            if p.points.len() >= min_points {
                out.push(training_piece(&p.points, k_max));
            }
        }
    }
    Ok(out)
}
