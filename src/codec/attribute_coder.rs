//! The context models of per-point attributes (spec §8.4, §8.6 - §8.9): each point's values are
//! predicted from the point before it or from its nearest neighbours among the chunk's last
//! direct points (the window), and the residuals coded with adaptive contexts.

use super::attributes::{Attributes, PointValues};
use super::chunk::ChunkModels;
use crate::cloud::Attribute;
use crate::entropy::{BitModel, Coder, IntModel};

/// What a point's attributes are predicted from (spec §8.4, §8.6, §8.7).
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum PointKind {
    /// A learned point: from the previous point.
    Plain,
    /// A direct point in the same cell as the voxel's point before it: from that point, in
    /// contexts of its own (the encoder sorts a cell's points by intensity, class and returns, so
    /// such a point's intensity delta is small and not negative, its other values mostly the same).
    Continues,
    /// Any other direct point: from its nearest neighbours among the chunk's last direct points.
    Starts,
}

/// The direct points a cell-starting point is predicted from: the chunk's last ones (spec §8.4).
const INTENSITY_WINDOW: usize = 32;
const _: () = assert!(INTENSITY_WINDOW == 32, "the prediction keys hold an age in 5 bits");
/// Spec §8.4: a larger per-axis cell difference counts as this, so that a distance (three squares,
/// under 2^42) and an age (under 32) fit one u64 key.
const MAX_AXIS_DISTANCE: u64 = (1 << 20) - 1;

/// The chunk's last direct points (spec §8.4, §8.6, §8.7): global cell, quantised intensity,
/// class and returns symbol, a ring buffer whose newest entry is at
/// `(next + INTENSITY_WINDOW - 1) % INTENSITY_WINDOW`.
#[derive(Clone)]
pub(super) struct Window {
    cells: [[u64; 3]; INTENSITY_WINDOW],
    intensity: [u16; INTENSITY_WINDOW],
    class: [u8; INTENSITY_WINDOW],
    returns: [u8; INTENSITY_WINDOW],
    flags: [u8; INTENSITY_WINDOW],
    colour: [[u16; 3]; INTENSITY_WINDOW],
    len: usize,
    next: usize,
}

impl Default for Window {
    fn default() -> Self {
        Window {
            cells: [[0; 3]; INTENSITY_WINDOW],
            intensity: [0; INTENSITY_WINDOW],
            class: [0; INTENSITY_WINDOW],
            returns: [0; INTENSITY_WINDOW],
            flags: [0; INTENSITY_WINDOW],
            colour: [[0; 3]; INTENSITY_WINDOW],
            len: 0,
            next: 0,
        }
    }
}

/// The (up to) three entries of the window nearest a point, nearest first, as slot indices.
#[derive(Clone, Copy, Default)]
struct Nearest {
    found: usize,
    slots: [usize; 3],
}

impl Nearest {
    /// The first three values, a missing one repeating the one before it (spec §8.4); `None`
    /// without neighbours.
    fn values<T: Copy>(&self, of: &[T; INTENSITY_WINDOW]) -> Option<[T; 3]> {
        let n1 = of[*self.slots.first().filter(|_| self.found > 0)?];
        let n2 = if self.found > 1 { of[self.slots[1]] } else { n1 };
        let n3 = if self.found > 2 { of[self.slots[2]] } else { n2 };
        Some([n1, n2, n3])
    }
}

impl Window {
    fn slot(&self, age: usize) -> usize {
        (self.next + INTENSITY_WINDOW - 1 - age) % INTENSITY_WINDOW
    }

    /// The three nearest by squared distance in cells (each axis's difference capped at 2^20 - 1),
    /// ties to the newer: the three smallest keys D × 32 + age, which are distinct, kept sorted
    /// without branches.
    fn nearest(&self, cell: [u64; 3]) -> Nearest {
        let mut k = [u64::MAX; 3];
        for age in 0..self.len {
            let c = &self.cells[self.slot(age)];
            let axis = |a: usize| c[a].abs_diff(cell[a]).min(MAX_AXIS_DISTANCE);
            let (dx, dy, dz) = (axis(0), axis(1), axis(2));
            let key = (dx * dx + dy * dy + dz * dz) << 5 | age as u64;
            k = [k[0].min(key), k[1].min(k[0].max(key)), k[2].min(k[1].max(key))];
        }
        let found = k.iter().filter(|&&x| x != u64::MAX).count();
        Nearest { found, slots: k.map(|key| self.slot((key & 31) as usize)) }
    }

    fn push(&mut self, cell: [u64; 3], v: PointValues) {
        let i = self.next;
        (self.cells[i], self.intensity[i], self.class[i]) = (cell, v.intensity, v.class);
        (self.returns[i], self.flags[i], self.colour[i]) = (v.returns, v.flags, v.colour);
        self.next = (self.next + 1) % INTENSITY_WINDOW;
        self.len = (self.len + 1).min(INTENSITY_WINDOW);
    }
}

/// Context classes (spec §8.4): the previous delta (its magnitude's bit length, 0 to 5) and value
/// (half its bit length, 0 to 3) for plain and continuing points; the neighbours' spread (its
/// bit length, 0 to 7, or 8 without neighbours) and the prediction (half its bit length) for
/// starting points.
const DELTA_CLASSES: usize = 6;
const LEVEL_CLASSES: usize = 4;
const SPREAD_CLASSES: usize = 9;
const CONTINUES_BASE: usize = DELTA_CLASSES * LEVEL_CLASSES;
const STARTS_BASE: usize = 2 * CONTINUES_BASE;
const INTENSITY_MODELS: usize = STARTS_BASE + SPREAD_CLASSES * LEVEL_CLASSES;

/// The intensity models of a chunk and what they predict from (spec §8.4).
#[derive(Clone)]
pub(super) struct IntensityModels {
    models: Vec<IntModel>,
    prev: i64,
    prev_delta: i64,
}

impl Default for IntensityModels {
    fn default() -> Self {
        IntensityModels { models: vec![IntModel::default(); INTENSITY_MODELS], prev: 0, prev_delta: 0 }
    }
}

fn bit_length(v: u64) -> usize {
    (64 - v.leading_zeros()) as usize
}

impl IntensityModels {
    /// The prediction and the model index of a point (spec §8.4); `near` and `window` are used
    /// for a starting point only.
    fn predict(&self, kind: PointKind, near: &Nearest, window: &Window) -> (i64, usize) {
        let level = |v: i64| (bit_length(v.unsigned_abs()) / 2).min(LEVEL_CLASSES - 1);
        let d = bit_length(self.prev_delta.unsigned_abs()).min(DELTA_CLASSES - 1);
        let by_prev = d * LEVEL_CLASSES + level(self.prev);
        match kind {
            PointKind::Plain => (self.prev, by_prev),
            PointKind::Continues => (self.prev, CONTINUES_BASE + by_prev),
            PointKind::Starts => {
                let Some([n1, n2, n3]) = near.values(&window.intensity).map(|v| v.map(i64::from)) else {
                    return (self.prev, STARTS_BASE + (SPREAD_CLASSES - 1) * LEVEL_CLASSES + level(self.prev));
                };
                let median = n1.max(n2).min(n1.min(n2).max(n3));
                let spread = n1.abs_diff(n2).max(n1.abs_diff(n3));
                let s = bit_length(spread).min(SPREAD_CLASSES - 2);
                (median, STARTS_BASE + s * LEVEL_CLASSES + level(median))
            }
        }
    }

    fn update(&mut self, v: u16) {
        (self.prev, self.prev_delta) = (v as i64, v as i64 - self.prev);
    }

    /// Codes intensity `v` (the encoder's); `None` when the decoded value leaves 0..=65535
    /// (corrupt input).
    fn code<C: Coder>(&mut self, c: &mut C, v: u16, kind: PointKind, near: &Nearest, window: &Window) -> Option<u16> {
        let (pred, i) = self.predict(kind, near, window);
        let v = u16::try_from(pred.checked_add(c.int(&mut self.models[i], v as i64 - pred))?).ok()?;
        self.update(v);
        Some(v)
    }
}

/// Context groups of the `same` flag (spec §8.6): plain, continuing, starting without neighbours,
/// and starting with one, two or three distinct values among the three nearest.
const CLASS_GROUPS: usize = 6;
/// Spec §8.6: where a starting point lies against its nearest neighbours in z (below all, between,
/// above all); 1 for the other points.
const CLASS_HEIGHTS: usize = 3;

/// The models of a byte-valued attribute of a chunk, the class (spec §8.6) or the returns symbol
/// (§8.7): whether a point's value is the predicted one, by context group, height class and
/// predicted value, and otherwise the value as 8 bits down a binary tree of contexts, one tree per
/// predicted value (a miss is mostly the other value of a pair, such as ground beside vegetation).
#[derive(Clone)]
pub(super) struct SymbolModels {
    same: Vec<BitModel>,
    tree: Vec<BitModel>,
    prev: u8,
}

impl Default for SymbolModels {
    fn default() -> Self {
        SymbolModels {
            same: vec![BitModel::default(); CLASS_GROUPS * CLASS_HEIGHTS * 256],
            tree: vec![BitModel::default(); 256 * 255],
            prev: 0,
        }
    }
}

impl SymbolModels {
    /// The predicted value and the context group of a point (spec §8.6), `of` the window's
    /// values of this attribute.
    fn predict(&self, kind: PointKind, near: &Nearest, of: &[u8; INTENSITY_WINDOW]) -> (u8, usize) {
        match kind {
            PointKind::Plain => (self.prev, 0),
            PointKind::Continues => (self.prev, 1),
            PointKind::Starts => match near.values(of) {
                None => (self.prev, 2),
                // The majority of the three nearest, else the nearest.
                Some([n1, n2, n3]) => {
                    let distinct = 1 + (n2 != n1) as usize + (n3 != n1 && n3 != n2) as usize;
                    (if n2 == n3 { n2 } else { n1 }, 2 + distinct)
                }
            },
        }
    }

    /// The index of the `same` context (spec §8.6): a starting point's height class counts how
    /// many of the neighbours found lie in a lower z cell (none: 0, all: 2, some: 1).
    fn context(kind: PointKind, group: usize, pred: u8, near: &Nearest, window: &Window, cell: [u64; 3]) -> usize {
        let height = if kind == PointKind::Starts && near.found > 0 {
            let below = near.slots[..near.found].iter().filter(|&&s| window.cells[s][2] < cell[2]).count();
            if below == 0 {
                0
            } else if below == near.found {
                2
            } else {
                1
            }
        } else {
            1
        };
        (group * CLASS_HEIGHTS + height) * 256 + pred as usize
    }

    /// Codes value `v` (the encoder's) of this attribute, `of` the window's values of it.
    fn code<C: Coder>(&mut self, c: &mut C, v: u8, kind: PointKind, near: &Nearest, window: &Window, of: Of) -> u8 {
        let (pred, g) = self.predict(kind, near, of.window);
        let v = if c.bit(&mut self.same[Self::context(kind, g, pred, near, window, of.cell)], v == pred) {
            pred
        } else {
            // 8 bits down the predicted value's tree, most significant first.
            let tree = &mut self.tree[pred as usize * 255..][..255];
            let mut node = 1usize;
            for b in (0..8).rev() {
                node = 2 * node + c.bit(&mut tree[node - 1], (v >> b) & 1 == 1) as usize;
            }
            (node - 256) as u8
        };
        self.prev = v;
        v
    }
}

/// The colour models of a chunk and what they predict from (spec §8.9).
#[derive(Clone)]
pub(super) struct ColourModels {
    green: Vec<IntModel>,
    red: Vec<IntModel>,
    blue: Vec<IntModel>,
    prev: [u16; 3],
    prev_green_residual: i64,
}

/// Spec §8.9 context classes: for green, a plain or continuing point by the bit length of its
/// predecessor's green residual (0 to 8), a starting point by the bit length of its neighbours'
/// green spread (0 to 8) or 9 without neighbours; for red and blue, by kind (plain, continuing,
/// starting) and the bit length of the point's own green residual (0 to 9).
const GREEN_CLASSES: usize = 10;
const CHROMA_CLASSES: usize = 10;

impl Default for ColourModels {
    fn default() -> Self {
        ColourModels {
            green: vec![IntModel::default(); 3 * GREEN_CLASSES],
            red: vec![IntModel::default(); 3 * CHROMA_CLASSES],
            blue: vec![IntModel::default(); 3 * CHROMA_CLASSES],
            prev: [0; 3],
            prev_green_residual: 0,
        }
    }
}

impl ColourModels {
    /// The prediction (red, green, blue), the kind's index (plain 0, continuing 1, starting 2)
    /// and the green model's index of a point (spec §8.9).
    fn predict(&self, kind: PointKind, near: &Nearest, window: &Window) -> ([i64; 3], usize, usize) {
        let by_prev = bit_length(self.prev_green_residual.unsigned_abs()).min(GREEN_CLASSES - 2);
        let prev = self.prev.map(i64::from);
        match kind {
            PointKind::Plain => (prev, 0, by_prev),
            PointKind::Continues => (prev, 1, GREEN_CLASSES + by_prev),
            PointKind::Starts => {
                let Some([n1, n2, n3]) = near.values(&window.colour) else {
                    return (prev, 2, 2 * GREEN_CLASSES + GREEN_CLASSES - 1);
                };
                let median = |k: usize| {
                    let (a, b, c) = (n1[k] as i64, n2[k] as i64, n3[k] as i64);
                    a.max(b).min(a.min(b).max(c))
                };
                let g = [n1[1], n2[1], n3[1]].map(i64::from);
                let spread = g[0].abs_diff(g[1]).max(g[0].abs_diff(g[2]));
                let s = bit_length(spread).min(GREEN_CLASSES - 2);
                ([median(0), median(1), median(2)], 2, 2 * GREEN_CLASSES + s)
            }
        }
    }

    fn chroma_model(kind: usize, green_residual: i64) -> usize {
        kind * CHROMA_CLASSES + bit_length(green_residual.unsigned_abs()).min(CHROMA_CLASSES - 1)
    }

    /// Codes colour `v` (the encoder's): green, then red and blue less green; `None` when a
    /// decoded channel leaves 0..=`max` (corrupt input).
    fn code<C: Coder>(
        &mut self,
        c: &mut C,
        v: [u16; 3],
        kind: PointKind,
        near: &Nearest,
        window: &Window,
        max: u16,
    ) -> Option<[u16; 3]> {
        let (p, k, g) = self.predict(kind, near, window);
        let d = [0, 1, 2].map(|i| v[i] as i64 - p[i]);
        let dg = c.int(&mut self.green[g], d[1]);
        let m = Self::chroma_model(k, dg);
        let dr = c.int(&mut self.red[m], d[0] - d[1]).checked_add(dg)?;
        let db = c.int(&mut self.blue[m], d[2] - d[1]).checked_add(dg)?;
        let channel = |p: i64, d: i64| p.checked_add(d).and_then(|v| u16::try_from(v).ok()).filter(|&v| v <= max);
        let v = [channel(p[0], dr)?, channel(p[1], dg)?, channel(p[2], db)?];
        (self.prev, self.prev_green_residual) = (v, dg);
        Some(v)
    }
}

/// A point's global cell and the window's values of the attribute being coded.
#[derive(Clone, Copy)]
struct Of<'a> {
    cell: [u64; 3],
    window: &'a [u8; INTENSITY_WINDOW],
}

/// Codes one point's attributes (spec §8, step 4): its intensity, class, returns, flags and
/// colour, those of `a`; `cell` is the global cell of a direct point (`kind` not plain), `v` the
/// encoder's values. `None` for an intensity outside 0..=65535 or a colour channel outside its
/// range (corrupt input).
pub(super) fn code_attributes<C: Coder>(
    c: &mut C,
    m: &mut ChunkModels,
    a: Attributes,
    kind: PointKind,
    cell: [u64; 3],
    v: PointValues,
) -> Option<PointValues> {
    let near = if kind == PointKind::Starts && a.window() { m.window.nearest(cell) } else { Nearest::default() };
    let w = &m.window;
    let mut out = PointValues::default();
    if a.has(Attribute::Intensity) {
        let k = if a.by_cell { kind } else { PointKind::Plain };
        out.intensity = m.intensity.code(c, v.intensity, k, &near, w)?;
    }
    if a.has(Attribute::Classification) {
        out.class = m.class.code(c, v.class, kind, &near, w, Of { cell, window: &w.class });
    }
    if a.has(Attribute::Returns) {
        out.returns = m.returns.code(c, v.returns, kind, &near, w, Of { cell, window: &w.returns });
    }
    if a.has(Attribute::Flags) {
        out.flags = m.flags.code(c, v.flags, kind, &near, w, Of { cell, window: &w.flags });
    }
    if a.has(Attribute::Colour) {
        out.colour = m.colour.code(c, v.colour, kind, &near, w, a.colour_max)?;
    }
    if kind != PointKind::Plain && a.window() {
        m.window.push(cell, out);
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intensity_prediction_follows_the_spec_ranking() {
        // Spec §8.4 as written: rank the window by (D, age), take three, repeat the last if short.
        fn spec(window: &[([u64; 3], u16)], cell: [u64; 3], prev: i64) -> (i64, usize) {
            let lv = |v: i64| ((64 - v.unsigned_abs().leading_zeros()) as usize >> 1).min(3);
            if window.is_empty() {
                return (prev, 48 + 8 * 4 + lv(prev));
            }
            let mut ranked: Vec<(u64, usize, i64)> = window
                .iter()
                .rev()
                .enumerate()
                .map(|(age, (c, v))| {
                    let d: u64 = (0..3).map(|a| c[a].abs_diff(cell[a]).min((1 << 20) - 1).pow(2)).sum();
                    (d, age, *v as i64)
                })
                .collect();
            ranked.sort();
            let n: Vec<i64> = (0..3).map(|k| ranked[k.min(ranked.len() - 1)].2).collect();
            let mut m = n.clone();
            m.sort();
            let spread = n[0].abs_diff(n[1]).max(n[0].abs_diff(n[2]));
            let s = ((64 - spread.leading_zeros()) as usize).min(7);
            (m[1], 48 + s * 4 + lv(m[1]))
        }
        let mut r = below(11);
        let mut models = IntensityModels::default();
        let mut w = Window::default();
        let mut all: Vec<([u64; 3], u16)> = Vec::new();
        for i in 0..3000 {
            // Small coordinates (many ties), sometimes far ones (the 2^31 cap).
            let far = if i % 97 == 0 { 1 << 40 } else { 0 };
            let cell = [r(6) + far, r(6), r(3)];
            let window = &all[all.len().saturating_sub(INTENSITY_WINDOW)..];
            let got = models.predict(PointKind::Starts, &w.nearest(cell), &w);
            assert_eq!(got, spec(window, cell, models.prev), "point {i}");
            let v = r(300) as u16;
            models.update(v);
            w.push(cell, PointValues { intensity: v, ..Default::default() });
            all.push((cell, v));
        }
    }

    /// A seeded generator of integers below its argument (an LCG: the tests need no better).
    fn below(mut seed: u64) -> impl FnMut(u64) -> u64 {
        move |m| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 33) % m
        }
    }

    #[test]
    fn class_prediction_follows_the_spec() {
        // Spec §8.6 as written: the majority of the three nearest (missing ones repeat the one
        // before), else the nearest; the group by how many distinct classes they hold.
        let mut r = below(5);
        let mut models = SymbolModels::default();
        let mut w = Window::default();
        let mut all: Vec<([u64; 3], u8)> = Vec::new();
        let mut heights = [0; 3];
        for i in 0..2000 {
            let cell = [r(5), r(5), r(3)];
            let window = &all[all.len().saturating_sub(INTENSITY_WINDOW)..];
            // The prediction, the group and the `same` context.
            let want = if window.is_empty() {
                (models.prev, 2, (2 * 3 + 1) * 256 + models.prev as usize)
            } else {
                let mut ranked: Vec<(u64, usize, u8, u64)> = window
                    .iter()
                    .rev()
                    .enumerate()
                    .map(|(age, (c, v))| ((0..3).map(|a| c[a].abs_diff(cell[a]).pow(2)).sum(), age, *v, c[2]))
                    .collect();
                ranked.sort();
                let n: Vec<u8> = (0..3).map(|k| ranked[k.min(ranked.len() - 1)].2).collect();
                let mut distinct = n.clone();
                distinct.sort();
                distinct.dedup();
                let majority = if n[1] == n[2] { n[1] } else { n[0] };
                let found = ranked.len().min(3);
                let below = ranked[..found].iter().filter(|e| e.3 < cell[2]).count();
                let height = if below == 0 {
                    0
                } else if below == found {
                    2
                } else {
                    1
                };
                heights[height] += 1;
                let group = 2 + distinct.len();
                (majority, group, (group * 3 + height) * 256 + majority as usize)
            };
            let near = w.nearest(cell);
            let (pred, group) = models.predict(PointKind::Starts, &near, &w.class);
            let context = SymbolModels::context(PointKind::Starts, group, pred, &near, &w, cell);
            assert_eq!((pred, group, context), want, "point {i}");
            let c = [1u8, 2, 2, 6, 200][r(5) as usize];
            models.prev = c;
            w.push(cell, PointValues { class: c, ..Default::default() });
            all.push((cell, c));
        }
        assert!(heights.iter().all(|&h| h > 20), "every height class is exercised: {heights:?}");
        assert_eq!(models.predict(PointKind::Continues, &Nearest::default(), &w.class), (models.prev, 1));
        assert_eq!(models.predict(PointKind::Plain, &Nearest::default(), &w.class), (models.prev, 0));
        // Other points take height class 1.
        let prev = models.prev as usize;
        let near = w.nearest([0, 0, 9]);
        assert_eq!(
            SymbolModels::context(PointKind::Continues, 1, models.prev, &near, &w, [0, 0, 9]),
            (3 + 1) * 256 + prev
        );
    }
}
