//! The split rule for voxels with more points than a model's decoder emits.
//!
//! A voxel box with more than `max_points` points is cut into its 8 octants at the box centre
//! (a point exactly on a cut goes to the upper side), children in Morton order (x is the lowest
//! bit: child = x_hi | y_hi << 1 | z_hi << 2), empty children dropped, recursively, until every
//! piece holds at most `max_points`. After [`MAX_DEPTH`] levels (only reachable with many
//! coincident points) a piece is cut by input order into runs of `max_points`. Training
//! (`pct-learned`) uses the same function, so the model is trained on exactly the pieces the
//! codec will code.

/// Octree levels before falling back to cutting by input order.
pub const MAX_DEPTH: u32 = 12;

/// One piece of a voxel: the indices of its points (increasing) and its box.
#[derive(Debug, Clone, PartialEq)]
pub struct Piece {
    pub indices: Vec<usize>,
    pub box_min: [f32; 3],
    pub box_size: [f32; 3],
    /// Octree depth (0 = the voxel itself).
    pub depth: u32,
}

/// Splits the points of one voxel box into pieces of at most `max_points` points.
pub fn split(points: &[[f32; 3]], box_min: [f32; 3], box_size: [f32; 3], max_points: usize) -> Vec<Piece> {
    let max_points = max_points.max(1);
    let mut out = Vec::new();
    let all: Vec<usize> = (0..points.len()).collect();
    if all.is_empty() {
        return out;
    }
    recurse(points, all, box_min, box_size, 0, max_points, &mut out);
    out
}

fn recurse(
    points: &[[f32; 3]],
    indices: Vec<usize>,
    box_min: [f32; 3],
    box_size: [f32; 3],
    depth: u32,
    max_points: usize,
    out: &mut Vec<Piece>,
) {
    if indices.len() <= max_points {
        out.push(Piece { indices, box_min, box_size, depth });
        return;
    }
    if depth >= MAX_DEPTH {
        for run in indices.chunks(max_points) {
            out.push(Piece { indices: run.to_vec(), box_min, box_size, depth });
        }
        return;
    }
    let half = box_size.map(|s| s * 0.5);
    let mid: [f32; 3] = std::array::from_fn(|a| box_min[a] + half[a]);
    let mut children: [Vec<usize>; 8] = Default::default();
    for i in indices {
        let p = points[i];
        let c = usize::from(p[0] >= mid[0]) | usize::from(p[1] >= mid[1]) << 1 | usize::from(p[2] >= mid[2]) << 2;
        children[c].push(i);
    }
    for (c, child) in children.into_iter().enumerate() {
        if child.is_empty() {
            continue;
        }
        let cmin: [f32; 3] = std::array::from_fn(|a| if c >> a & 1 == 1 { mid[a] } else { box_min[a] });
        recurse(points, child, cmin, half, depth + 1, max_points, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_cover_every_point_once_and_fit() {
        let pts: Vec<[f32; 3]> =
            (0..1000).map(|i| [(i % 10) as f32 * 0.1, (i / 10 % 10) as f32 * 0.1, (i / 100) as f32]).collect();
        let pieces = split(&pts, [0.0; 3], [1.0, 1.0, 10.0], 128);
        let mut seen = vec![0u8; pts.len()];
        for p in &pieces {
            assert!(!p.indices.is_empty() && p.indices.len() <= 128);
            for &i in &p.indices {
                seen[i] += 1;
                for (a, &v) in pts[i].iter().enumerate() {
                    assert!(v >= p.box_min[a] && v <= p.box_min[a] + p.box_size[a]);
                }
            }
        }
        assert!(seen.iter().all(|&s| s == 1));
        assert!(pieces.len() > 1000 / 128);
    }

    #[test]
    fn small_voxel_is_one_piece_and_coincident_points_terminate() {
        let pts = vec![[0.5f32; 3]; 10];
        assert_eq!(split(&pts, [0.0; 3], [1.0; 3], 128).len(), 1);
        let many = vec![[0.25f32; 3]; 300];
        let pieces = split(&many, [0.0; 3], [1.0; 3], 128);
        assert_eq!(pieces.iter().map(|p| p.indices.len()).collect::<Vec<_>>(), vec![128, 128, 44]);
        assert_eq!(pieces[0].depth, MAX_DEPTH);
    }
}
