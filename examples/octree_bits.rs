//! How many bits a breadth-first octree with G-PCC-style neighbour contexts would need for the
//! same merged cells that `pct-enc --merge-duplicates` codes: an estimate (ideal adaptive
//! binary coding, -log2 of each context's running probability), not a codec. It measures the lever
//! a future direct mode could pull; see doc/learned.md.
//!
//! `cargo run --release --example octree_bits -- DIR STEP[,STEP...]`
#![allow(clippy::unwrap_used)]

use std::collections::HashSet;

/// Adaptive binary context: counts with a 1/2 prior (Krichevsky–Trofimov), halved at 1024 as a
/// range coder's adaptation would forget.
#[derive(Clone, Copy, Default)]
struct Ctx {
    n: [f64; 2],
}

impl Ctx {
    fn code(&mut self, bit: bool) -> f64 {
        let p = (self.n[bit as usize] + 0.5) / (self.n[0] + self.n[1] + 1.0);
        self.n[bit as usize] += 1.0;
        if self.n[0] + self.n[1] > 1024.0 {
            self.n = [self.n[0] / 2.0, self.n[1] / 2.0];
        }
        -p.log2()
    }
}

fn spread(x: u32) -> u64 {
    let mut v = x as u64 & 0x1f_ffff;
    v = (v | v << 32) & 0x1f00000000ffff;
    v = (v | v << 16) & 0x1f0000ff0000ff;
    v = (v | v << 8) & 0x100f00f00f00f00f;
    v = (v | v << 4) & 0x10c30c30c30c30c3;
    v = (v | v << 2) & 0x1249249249249249;
    v
}

fn morton(c: [u32; 3]) -> u64 {
    spread(c[0]) | spread(c[1]) << 1 | spread(c[2]) << 2
}

/// Bits of one cloud of distinct cells (coordinates below 2^depth).
fn octree_bits(cells: &[[u32; 3]], depth: u32) -> f64 {
    // Contexts: level class (4) x child octant (8) x adjacent parent neighbours (8) x other parent
    // neighbours (4: count 0..3) x earlier occupied siblings (3: 0, 1, 2+) x child-level neighbours
    // already coded on the lower side (4: count 0..3).
    let mut ctx = vec![Ctx::default(); 4 * 8 * 8 * 4 * 3 * 4];
    let mut bits = 0.0;
    let mut nodes: Vec<[u32; 3]> = vec![[0; 3]];
    for level in (0..depth).rev() {
        // `nodes` are the occupied boxes of edge 2^(level+1); their children have edge 2^level.
        let occupied: HashSet<[u32; 3]> = nodes.iter().copied().collect();
        let mut children: Vec<[u32; 3]> = cells.iter().map(|c| c.map(|v| v >> level)).collect();
        children.sort_unstable_by_key(|&c| morton(c));
        children.dedup();
        let child_set: HashSet<[u32; 3]> = children.iter().copied().collect();
        let mut coded: HashSet<[u32; 3]> = HashSet::new();
        let level_class = (level as usize).min(3);
        nodes.sort_unstable_by_key(|&c| morton(c));
        for &n in &nodes {
            let nb = |d: [i64; 3]| -> bool {
                let p: Option<[u32; 3]> = (0..3)
                    .map(|a| u32::try_from(n[a] as i64 + d[a]).ok())
                    .collect::<Option<Vec<_>>>()
                    .map(|v| [v[0], v[1], v[2]]);
                p.is_some_and(|p| occupied.contains(&p))
            };
            let mut siblings = 0usize;
            for o in 0..8u32 {
                let off = [o & 1, (o >> 1) & 1, (o >> 2) & 1];
                let child = std::array::from_fn(|a| n[a] * 2 + off[a]);
                let mut adjacent = 0usize;
                let mut other = 0usize;
                for a in 0..3 {
                    let mut d = [0i64; 3];
                    d[a] = if off[a] == 1 { 1 } else { -1 };
                    adjacent |= (nb(d) as usize) << a;
                    d[a] = -d[a];
                    other += nb(d) as usize;
                }
                let lower = (0..3)
                    .filter(|&a| {
                        child[a] > 0 && {
                            let mut p = child;
                            p[a] -= 1;
                            coded.contains(&p)
                        }
                    })
                    .count();
                let i = ((((level_class * 8 + o as usize) * 8 + adjacent) * 4 + other.min(3)) * 3 + siblings.min(2))
                    * 4
                    + lower;
                let bit = child_set.contains(&child);
                bits += ctx[i].code(bit);
                if bit {
                    siblings += 1;
                    coded.insert(child);
                }
            }
        }
        nodes = children;
    }
    bits
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = std::path::Path::new(&args[1]);
    let steps: Vec<f64> = args[2].split(',').map(|s| s.parse().unwrap()).collect();
    let mut files: Vec<_> = std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.retain(|p| p.extension().is_some_and(|e| e == "bin"));
    files.sort();
    println!("| step (m) | octree bits per input point | bits per occupied cell | occupied cells / points |");
    println!("|---|---|---|---|");
    for step in steps {
        let (mut bits, mut points, mut cells_total) = (0.0, 0usize, 0usize);
        for f in &files {
            let bytes = std::fs::read(f).unwrap();
            let cloud = pct::formats::kitti::read(&bytes, &pct::Budget::new(pct::Limits::default())).unwrap();
            let merged = pct::codec::merged_positions(&cloud.positions, step);
            let lo = cloud.bounds().unwrap().0;
            let cells: Vec<[u32; 3]> =
                merged.iter().map(|p| std::array::from_fn(|a| ((p[a] - lo[a]) / step).round() as u32)).collect();
            let max = cells.iter().flat_map(|c| c.iter()).copied().max().unwrap_or(0);
            let depth = 32 - max.leading_zeros();
            bits += octree_bits(&cells, depth);
            points += cloud.len();
            cells_total += cells.len();
        }
        println!(
            "| {step} | {:.3} | {:.2} | {:.3} |",
            bits / points as f64,
            bits / cells_total as f64,
            cells_total as f64 / points as f64
        );
    }
}
