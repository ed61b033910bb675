//! Trained initial contexts for the direct mode (spec §8.3.8, 1.17). A chunk's contexts start
//! fresh (spec §7.2), and a context pays for what it learns in its first few dozen bits; with
//! 32768 points a chunk and over a thousand trie contexts, that learning is a share of every
//! chunk. A file whose `CTXP` section names table 1 starts each direct context at the state
//! (`p0`, `seen`) that table gives it instead, fitted on KITTI `train` sweeps
//! (`examples/train_contexts.rs`): the probability its first bits follow, and how fast it should
//! still adapt. Integers only, so every machine decodes the same bits.

use super::direct::{self, CONTEXTS};
use super::encoder::check;
use super::grid::{cut_chunks, sorted_points, unmorton};
use super::{attributes::Quantised, EncodeError, EncodeOptions};
use crate::entropy::{BitModel, Coder, UINT_CONTEXTS};
use crate::PointCloud;
use std::sync::LazyLock;

/// Table 1's id in a `CTXP` section.
pub const TABLE_1: u8 = 1;
/// Table 1's text, normative (spec §8.3.8).
pub const TABLE_TEXT: &str = include_str!("../../spec/tables/ctx-1.txt");
/// Its SHA-256, as spec §8.3.8 gives it.
pub const TABLE_SHA256: &str = "cb6550e9ffab4d491df6638ea5eef5107e88e84535318b394fb4f4e21234a00a";

/// The direct mode's models in table order, and how many contexts each has (spec §8.3.8).
pub const MODELS: [(&str, usize); 6] = [
    ("single", CONTEXTS),
    ("lone", CONTEXTS),
    ("both", CONTEXTS),
    ("side", CONTEXTS),
    ("dup_unknown", UINT_CONTEXTS),
    ("dup_many", UINT_CONTEXTS),
];
/// Contexts a table gives an initial state to.
pub const ENTRIES: usize = 4 * CONTEXTS + 2 * UINT_CONTEXTS;
/// The state of a context no table names (spec §7.2).
const FRESH: (u16, u8) = (32768, 0);
/// Largest `seen` a table may give: the last entry of the shift table (spec §7.2).
const MAX_SEEN: u8 = 7;

/// A table of initial contexts: one per entry, in the order of [`MODELS`].
#[derive(Debug, Clone)]
pub struct Table {
    initial: Vec<BitModel>,
}

impl PartialEq for Table {
    fn eq(&self, other: &Table) -> bool {
        self.initial.iter().map(|m| m.state()).eq(other.initial.iter().map(|m| m.state()))
    }
}

impl Table {
    /// The table a `CTXP` section names, when this build has it.
    pub fn get(id: u8) -> Option<&'static Table> {
        static TABLE: LazyLock<Option<Table>> = LazyLock::new(|| Table::parse(TABLE_TEXT));
        match id {
            TABLE_1 => TABLE.as_ref(),
            _ => None,
        }
    }

    /// Parses a table's text (spec §8.3.8): `#` comment lines, then one line `model index p0
    /// seen` per context, every model's contexts in order; `None` when anything is off.
    pub fn parse(text: &str) -> Option<Table> {
        let mut lines = text.lines().filter(|l| !l.starts_with('#'));
        let mut initial = Vec::with_capacity(ENTRIES);
        for (name, count) in MODELS {
            for index in 0..count {
                let mut words = lines.next()?.split(' ');
                let (n, i, p0, seen) = (words.next()?, words.next()?, words.next()?, words.next()?);
                if n != name || i.parse::<usize>().ok()? != index || words.next().is_some() {
                    return None;
                }
                let (p0, seen) = (p0.parse::<u16>().ok()?, seen.parse::<u8>().ok()?);
                if seen > MAX_SEEN {
                    return None;
                }
                initial.push(BitModel::with_prior(p0, seen));
            }
        }
        lines.next().is_none().then_some(Table { initial })
    }

    /// The initial contexts, in the order of [`MODELS`].
    pub fn initial(&self) -> &[BitModel] {
        &self.initial
    }

    /// The table's text: `header` (comment lines), then one line per context.
    pub fn to_text(&self, header: &str) -> String {
        let mut out = String::from(header);
        let mut at = 0;
        for (name, count) in MODELS {
            for index in 0..count {
                let (p0, seen) = self.initial[at].state();
                out.push_str(&format!("{name} {index} {p0} {seen}\n"));
                at += 1;
            }
        }
        out
    }
}

/// Bits of one context's use in one chunk that the fit looks at: by then a context at the
/// slowest adaptation has kept about an eighth of its start.
const FIRST_BITS: u8 = 64;
/// Chunks per context the fit weighs at most (the first of the training set's).
const MAX_CHUNKS: usize = 512;

/// A [`Coder`] that records, for each direct context, the first bits each chunk codes with it: the
/// training set of a table. It needs the contexts made by [`Tally::models`], whose `p0` is their
/// entry, and leaves them so (the trie's decisions depend on the points alone).
#[derive(Debug, Clone)]
pub struct Tally {
    /// Per entry, each chunk's first bits (bit k the k-th) and how many.
    history: Vec<Vec<(u64, u8)>>,
    current: Vec<(u64, u8)>,
    touched: Vec<usize>,
}

impl Default for Tally {
    fn default() -> Self {
        Tally { history: vec![Vec::new(); ENTRIES], current: vec![(0, 0); ENTRIES], touched: Vec::new() }
    }
}

impl Coder for Tally {
    fn bit(&mut self, m: &mut BitModel, value: bool) -> bool {
        let entry = m.state().0 as usize;
        if let Some((bits, n)) = self.current.get_mut(entry) {
            if *n == 0 {
                self.touched.push(entry);
            }
            if *n < FIRST_BITS {
                *bits |= (value as u64) << *n;
                *n += 1;
            }
        }
        value
    }

    fn raw_bit(&mut self, value: bool) -> bool {
        value
    }

    // The trie codes neither: nothing to record.
    fn uniform(&mut self, value: u64, n: u32) -> u64 {
        value & crate::entropy::low_mask(n)
    }

    fn symbol(&mut self, _: &[u32], value: usize) -> usize {
        value
    }
}

impl Tally {
    /// Direct-mode contexts that name their entry, for coding into a tally.
    fn models() -> direct::Models {
        let ids: Vec<BitModel> = (0..ENTRIES).map(|i| BitModel::with_prior(i as u16, 0)).collect();
        direct::Models::from_initial(&ids)
    }

    fn end_chunk(&mut self) {
        for &e in &self.touched {
            let h = &mut self.history[e];
            if h.len() < MAX_CHUNKS {
                h.push(self.current[e]);
            }
            self.current[e] = (0, 0);
        }
        self.touched.clear();
    }

    /// Chunks recorded for the busiest context.
    pub fn chunks(&self) -> usize {
        self.history.iter().map(Vec::len).max().unwrap_or(0)
    }

    /// Records the direct-mode decisions of `cloud` on the grid as [`super::encode`] with `opts`
    /// cuts it (every voxel direct, no merging).
    pub fn add_grid(&mut self, cloud: &PointCloud, opts: &EncodeOptions) -> Result<(), EncodeError> {
        let cells = check(cloud, opts)?;
        let (lo, _) = cloud.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        let shape = direct::Shape::new(cells);
        let bare =
            EncodeOptions { intensity: false, classification: false, returns: false, colour: false, ..opts.clone() };
        let (values, _, _) = Quantised::of(cloud, &bare);
        let order = sorted_points(&cloud.positions, lo, opts.step, &shape, &values, false, 1);
        let (chunks, _) = cut_chunks(&order, opts.chunk_points);
        for chunk in chunks {
            let points = &order[chunk];
            let mut m = Tally::models();
            let mut start = 0;
            while start < points.len() {
                let voxel = points[start].voxel;
                let end = start + points[start..].iter().take_while(|p| p.voxel == voxel).count();
                let keys: Vec<u64> = points[start..end].iter().map(|p| p.cell).collect();
                direct::encode(self, &mut m, &shape, unmorton(voxel), &keys);
                start = end;
            }
            self.end_chunk();
        }
        Ok(())
    }

    /// The table whose every context starts where its recorded first bits cost the least (spec
    /// §7.2's adaptation run from each candidate state), a fresh context unless another state is
    /// strictly cheaper. Deterministic: the same tally gives the same table.
    pub fn fit(&self) -> Table {
        let initial = self.history.iter().map(|h| fit_context(h)).collect();
        Table { initial }
    }

    /// What the recorded bits cost from fresh contexts and from `table`'s, in bits.
    pub fn cost(&self, table: &Table) -> (f64, f64) {
        let fresh = BitModel::with_prior(FRESH.0, FRESH.1);
        self.history.iter().zip(&table.initial).fold((0.0, 0.0), |(a, b), (h, &m)| (a + cost(h, fresh), b + cost(h, m)))
    }
}

/// What `history`'s bits cost, each chunk's from `start`.
fn cost(history: &[(u64, u8)], start: BitModel) -> f64 {
    let mut total = 0.0;
    for &(bits, n) in history {
        let mut m = start;
        for k in 0..n {
            let bit = (bits >> k) & 1 != 0;
            total += m.cost(bit);
            m.adapt(bit);
        }
    }
    total
}

/// The cheapest start for one context's history: a coarse search over `p0` at each `seen`, then a
/// finer one about the best.
fn fit_context(history: &[(u64, u8)]) -> BitModel {
    let mut best = BitModel::with_prior(FRESH.0, FRESH.1);
    if history.is_empty() {
        return best;
    }
    let mut best_cost = cost(history, best);
    let mut consider = |p0: u16, seen: u8, best: &mut BitModel| {
        let m = BitModel::with_prior(p0, seen);
        let c = cost(history, m);
        if c < best_cost {
            best_cost = c;
            *best = m;
        }
    };
    for seen in 0..=MAX_SEEN {
        for k in 1..32u32 {
            consider((k * 2048) as u16, seen, &mut best);
        }
        consider(256, seen, &mut best);
        consider(65535 - 256, seen, &mut best);
    }
    let (p0, seen) = best.state();
    for d in (-1024i32..=1024).step_by(128) {
        let p = (p0 as i32 + d).clamp(16, 65535 - 16) as u16;
        consider(p, seen, &mut best);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_is_the_one_the_spec_names() {
        use crate::learned::{hash_hex, model_hash};
        assert_eq!(hash_hex(&model_hash(TABLE_TEXT.as_bytes())), TABLE_SHA256, "SHA-256 of the table");
        let spec = include_str!("../../spec/08-chunk-payload.md");
        assert!(spec.contains(TABLE_SHA256), "spec §8.3.8 gives the table's hash");
    }

    #[test]
    fn the_table_parses_round_trips_and_a_malformed_one_does_not() {
        let t = Table::get(TABLE_1).expect("spec/tables/ctx-1.txt parses");
        assert_eq!(t.initial().len(), ENTRIES);
        assert!(Table::get(2).is_none());
        let header: String = TABLE_TEXT.lines().take_while(|l| l.starts_with('#')).map(|l| format!("{l}\n")).collect();
        assert_eq!(t.to_text(&header), TABLE_TEXT);
        let first = TABLE_TEXT.lines().find(|l| l.starts_with("single 0 ")).unwrap_or_default();
        for bad in ["single 0 32768 8", "single 1 32768 0", "lone 0 32768 0", "single 0 65536 0", "single 0 1 0 0"] {
            assert!(Table::parse(&TABLE_TEXT.replacen(first, bad, 1)).is_none(), "{bad}");
        }
        assert!(Table::parse(&format!("{TABLE_TEXT}single 0 1 0\n")).is_none(), "an extra line");
        assert!(Table::parse(&TABLE_TEXT[..TABLE_TEXT.len() - 20]).is_none(), "cut short");
    }

    #[test]
    fn a_fit_never_costs_more_than_fresh_contexts_on_what_it_saw() {
        // A context whose first bits are mostly ones, one that alternates, one never used.
        let mut t = Tally::default();
        for chunk in 0..20u64 {
            t.history[0].push((!0 ^ (1 << (chunk % 7)), 40));
            t.history[1].push((0x5555_5555_5555_5555, 64));
        }
        let table = t.fit();
        let (fresh, fitted) = t.cost(&table);
        assert!(fitted < fresh, "{fitted} bits against {fresh}");
        let fresh_start = BitModel::with_prior(FRESH.0, FRESH.1);
        let (skewed, fair) = (cost(&t.history[0], fresh_start), cost(&t.history[0], table.initial[0]));
        assert!(fair < 0.8 * skewed, "mostly ones: {fair} bits against {skewed}");
        assert!(table.initial[0].state().0 < 8192, "mostly ones: p0 low, {:?}", table.initial[0].state());
        assert!(cost(&t.history[1], table.initial[1]) <= cost(&t.history[1], fresh_start), "alternating");
        assert_eq!(table.initial[2].state(), FRESH);
        assert_eq!(t.fit(), table, "deterministic");
    }
}
