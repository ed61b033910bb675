//! Scan chunks (spec §8.10, partition 1): a sweep's points in the order its sensor measured them,
//! each in spherical coordinates about a centre the chunk names (where the sensor was) and
//! predicted from the same beam's previous shot, as G-PCC's predictive geometry does. Two layouts
//! find that shot: [`lag`] (1.7), a fixed number of points back, and [`beams`] (1.9), the beam each
//! point names, from a table of the sensor's beams that the encoder finds in the sweep
//! ([`sensor`]). A 1.9 chunk names its layout; a 1.7 chunk has the lag layout. The shot layout
//! ([`shots`], 1.12) is the lag layout with each azimuth a whole number of shot steps.

pub mod beams;
mod cells;
pub mod lag;
pub mod ring_filter;
mod search;
pub mod sensor;
mod shots;

pub use cells::{cell_position, centre_cell, grid_cells, reconstruct_cell, sin_cos};
pub use lag::MAX_LAG;
pub use search::CentreSearch;
pub use shots::{input_steps, ShotParams};

use crate::entropy::{Coder, Decoder, Encoder, IntModel, UIntModel};

/// Angles are predicted in units of 2^-24 rad (0.06 mm of arc at 1 km).
pub const FINE_BITS: u32 = 24;
/// Largest range, in steps: 2^24 - 1, so that the finest angle (2^-24 rad) still keeps a point
/// within half a step of arc (see [`angle_bits`]). Farther points would be coarser than that, so
/// such a cloud (points farther apart than that) is not coded in scan order.
pub const MAX_RANGE: i64 = (1 << FINE_BITS) - 1;
/// Largest magnitude of an angle in units of 2^-24 rad: 2^26 > π · 2^24.
pub(crate) const MAX_FINE_ANGLE: i64 = 1 << 26;
/// Contexts by the previous residual's bit length, 0..=12.
pub(crate) const CLASSES: usize = 13;
/// Intensity contexts: the previous intensity residual's class times three range-residual
/// classes (the same surface, near, a jump).
const INTENSITY_MODELS: usize = CLASSES * 3;

/// A point quantised in spherical coordinates (spec §8.10).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Spherical {
    /// Distance from the origin, in steps.
    pub range: i64,
    /// Elevation above the xy plane, in units of 2^-k rad, k = [`angle_bits`]`(range)`.
    pub elevation: i64,
    /// Azimuth from +x towards +y, in units of 2^-k rad.
    pub azimuth: i64,
}

/// `k`, the angles' resolution of a point at `range` steps: the smallest k with 2^k > range (the
/// bit length of `range`, at most 24). An input point at range r ≤ range + 1/2 steps is then
/// within half a unit of angle, r / (2 (range + 1)) < 1/2 step of arc, of its decoded direction,
/// and within √(1/4 + 1/2) ≈ 0.87 step of its decoded position (spec §10.4).
pub fn angle_bits(range: i64) -> u32 {
    (64 - (range.max(0) as u64).leading_zeros()).min(FINE_BITS)
}

/// Quantises `p` (metres about the chunk's centre) at `step`; `None` when its range exceeds
/// [`MAX_RANGE`] steps.
pub fn quantise(p: [f64; 3], step: f64) -> Option<Spherical> {
    let rho = p[0].hypot(p[1]);
    let r = (rho.hypot(p[2]) / step).round();
    if r.is_nan() || r > MAX_RANGE as f64 {
        return None;
    }
    let range = r as i64;
    let unit = (1u64 << angle_bits(range)) as f64;
    let elevation = (p[2].atan2(rho) * unit).round() as i64;
    let azimuth = (p[1].atan2(p[0]) * unit).round() as i64;
    Some(Spherical { range, elevation, azimuth })
}

/// Spec §10.4: the position in metres of a point of a chunk whose centre is `centre`.
pub fn position(centre: [f64; 3], s: Spherical, step: f64) -> [f64; 3] {
    let unit = (1u64 << angle_bits(s.range)) as f64;
    let r = s.range as f64 * step;
    let (st, ct) = (s.elevation as f64 / unit).sin_cos();
    let (sf, cf) = (s.azimuth as f64 / unit).sin_cos();
    [centre[0] + r * ct * cf, centre[1] + r * ct * sf, centre[2] + r * st]
}

/// `fine` (units of 2^-24 rad) rounded half up to units of 2^-k rad.
pub(crate) fn to_grid(fine: i64, k: u32) -> i64 {
    let shift = FINE_BITS - k;
    if shift == 0 {
        return fine;
    }
    (fine + (1 << (shift - 1))) >> shift
}

pub(crate) fn class(v: i64) -> usize {
    ((64 - v.unsigned_abs().leading_zeros()) as usize).min(CLASSES - 1)
}

fn range_class(dr: i64) -> usize {
    match dr.unsigned_abs() {
        0..=1 => 0,
        2..=15 => 1,
        _ => 2,
    }
}

pub(crate) fn fine(s: &Spherical) -> (i64, i64) {
    let shift = FINE_BITS - angle_bits(s.range);
    (s.elevation << shift, s.azimuth << shift)
}

/// Spec §8.10: the point whose residuals `d` (range, elevation, azimuth) are against the
/// prediction `(range, fine elevation, fine azimuth)`; an error when it is out of bounds.
pub(crate) fn point_from(pred: (i64, i64, i64), d: [i64; 3]) -> Result<Spherical, String> {
    let (pr, pe, pa) = pred;
    let range = pr.checked_add(d[0]).filter(|r| (0..=MAX_RANGE).contains(r));
    let Some(range) = range else {
        return Err(format!("range {pr} + {} is outside 0..=2^24-1", d[0]));
    };
    let k = angle_bits(range);
    // |pred| ≤ 2^28 and |the residual| < 2^63 keep this exact; larger is an error.
    let angle = |pred_fine: i64, residual: i64, what: &str| -> Result<i64, String> {
        let v = to_grid(pred_fine, k).checked_add(residual);
        match v.filter(|v| v.unsigned_abs() <= (MAX_FINE_ANGLE >> (FINE_BITS - k)) as u64) {
            Some(v) => Ok(v),
            None => Err(format!("{what} outside ±2^26 units of 2^-24 rad")),
        }
    };
    Ok(Spherical { range, elevation: angle(pe, d[1], "elevation")?, azimuth: angle(pa, d[2], "azimuth")? })
}

/// The intensities of a chunk, each predicted from the last one of its slot (the point before in
/// the lag layout, the same beam's previous shot in the beam layout; a slot's first from the
/// point before), in contexts of that slot's last residual class and of the range residual.
pub(crate) struct Intensities {
    models: Vec<IntModel>,
    /// Per slot: the last quantised intensity and the class of its residual; `None` before any.
    slots: Vec<Option<(i64, usize)>>,
    last: i64,
}

impl Intensities {
    pub fn new(slots: usize) -> Intensities {
        Intensities { models: vec![IntModel::default(); INTENSITY_MODELS], slots: vec![None; slots], last: 0 }
    }

    fn context(&self, slot: usize, dr: i64) -> (i64, usize) {
        let (prev, c) = self.slots[slot].unwrap_or((self.last, 0));
        (prev, c * 3 + range_class(dr))
    }

    fn update(&mut self, slot: usize, v: i64, di: i64) {
        self.slots[slot] = Some((v, class(di)));
        self.last = v;
    }

    /// Codes intensity `value` (the encoder's) of a point of `slot` whose range residual is `dr`;
    /// an error when the decoded value leaves 0..=65535.
    pub fn code<C: Coder>(&mut self, c: &mut C, slot: usize, value: u16, dr: i64) -> Result<u16, String> {
        let (prev, ctx) = self.context(slot, dr);
        let di = c.int(&mut self.models[ctx], value as i64 - prev);
        let Some(v) = prev.checked_add(di).filter(|v| (0..=u16::MAX as i64).contains(v)) else {
            return Err(format!("intensity {prev} + {di} is outside 0..=65535"));
        };
        self.update(slot, v, di);
        Ok(v as u16)
    }
}

/// What a chunk's walk codes: the encoder's points, their quantised intensities (when coded) and
/// their cells (in a cells chunk), or the decoder's count of points and whether they have
/// intensities.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Source<'a> {
    Points(&'a [Spherical], Option<&'a [u16]>, Option<&'a [[i64; 3]]>),
    Count(usize, bool),
}

impl Source<'_> {
    pub fn len(&self) -> usize {
        match self {
            Source::Points(p, ..) => p.len(),
            Source::Count(n, _) => *n,
        }
    }

    pub fn has_intensity(&self) -> bool {
        match self {
            Source::Points(_, v, _) => v.is_some(),
            Source::Count(_, v) => *v,
        }
    }

    /// The encoder's points.
    pub fn points(&self) -> Option<&[Spherical]> {
        match self {
            Source::Points(p, ..) => Some(p),
            Source::Count(..) => None,
        }
    }

    /// Point `j`: the encoder's, or a placeholder the decoder's coder ignores.
    pub fn point(&self, j: usize) -> Spherical {
        self.points().map_or(Spherical { range: 0, elevation: 0, azimuth: 0 }, |p| p[j])
    }

    /// Intensity `j`: the encoder's, or a placeholder.
    pub fn intensity(&self, j: usize) -> u16 {
        match self {
            Source::Points(_, Some(v), _) => v[j],
            _ => 0,
        }
    }

    /// Cell `j`: the encoder's, or a placeholder.
    fn cell(&self, j: usize) -> [i64; 3] {
        match self {
            Source::Points(_, _, Some(c)) => c[j],
            _ => [0; 3],
        }
    }
}

/// The points, (when the chunk has them) quantised intensities and (in a cells chunk) cells a
/// chunk's walk coded.
#[derive(Debug, Clone)]
pub(crate) struct Coded {
    pub points: Vec<Spherical>,
    pub intensity: Option<Vec<u16>>,
    pub cells: Option<Vec<[i64; 3]>>,
    /// Which points are one ring, for the ring filter (spec §10.5).
    pub rings: ring_filter::Rings,
    corrections: cells::Corrections,
}

impl Coded {
    /// Spec §10.3 (1.18): each point followed by `copies[j] - 1` copies of it, with its
    /// intensity and cell, in its ring (see [`expand`]).
    fn expanded(self, copies: &[u8]) -> Coded {
        fn repeat<T: Copy>(v: &[T], copies: &[u8]) -> Vec<T> {
            v.iter().zip(copies).flat_map(|(x, &c)| std::iter::repeat_n(*x, c as usize)).collect()
        }
        let (points, rings) = expand(&self.points, &self.rings, copies);
        Coded {
            points,
            intensity: self.intensity.map(|v| repeat(&v, copies)),
            cells: self.cells.map(|v| repeat(&v, copies)),
            rings,
            corrections: self.corrections,
        }
    }

    fn with_capacity(src: &Source, cells: bool) -> Coded {
        let n = src.len();
        Coded {
            points: Vec::with_capacity(n),
            intensity: src.has_intensity().then(|| Vec::with_capacity(n)),
            cells: cells.then(|| Vec::with_capacity(n)),
            rings: ring_filter::Rings::Lag(1),
            corrections: cells::Corrections::new(cells),
        }
    }

    /// Appends point `j` of `src`, decoded as `point`: after its cell's correction (in a cells
    /// chunk) and its intensity (coded by `intensity`) when the chunk has them; an error when the
    /// payload ended within the point.
    fn push<C: Coder>(
        &mut self,
        c: &mut C,
        src: &Source,
        j: usize,
        point: Spherical,
        intensity: impl FnOnce(&mut C) -> Result<u16, String>,
    ) -> Result<(), String> {
        if let Some(cells) = self.cells.as_mut() {
            let cell = self.corrections.code(c, point, src.cell(j)).map_err(|e| format!("point {j}: {e}"))?;
            cells.push(cell);
        }
        if let Some(values) = self.intensity.as_mut() {
            values.push(intensity(c).map_err(|e| format!("point {j}: {e}"))?);
        }
        if c.overrun() {
            return Err(format!("the payload ends within point {j}"));
        }
        self.points.push(point);
        Ok(())
    }
}

/// How the points of a 1.9 chunk find the same beam's previous shot (spec §8.10).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// A fixed number of points back (the only layout of 1.7).
    Lag = 0,
    /// Each point names its beam, from the chunk's table of beams.
    Beams = 1,
    /// The lag layout with azimuths in whole shot steps (1.12).
    Shots = 4,
}

/// The sensor's beams as the encoder found them, for one chunk: the table (each beam's elevation
/// in units of 2^-24 rad, in firing order), the azimuth step and each point's beam.
#[derive(Debug, Clone, Copy)]
pub struct ChunkBeams<'a> {
    pub elevations: &'a [i64],
    /// The azimuth between a beam's shots, in units of 2^-24 rad.
    pub azimuth_step: i64,
    pub beam_of: &'a [u16],
}

/// The encoder's choice of layout for a chunk, with what the layout needs.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Choice<'a> {
    Lag(usize),
    Beams(ChunkBeams<'a>),
    Shots(ShotParams),
}

/// What a scan-order chunk names before its points (spec §8.10): nothing (1.7: the lag layout),
/// its layout (1.9), its layout and whether it codes cells (1.10), or also the shot layout (1.12).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Frame {
    Unframed,
    Layouts,
    Cells,
    Shots,
}

impl Frame {
    /// What the chunks of a file of minor version `minor` name.
    pub fn of_minor(minor: u16) -> Frame {
        match minor {
            m if m >= crate::container::SCAN_SHOTS_MINOR => Frame::Shots,
            m if m >= crate::container::SCAN_CELLS_MINOR => Frame::Cells,
            m if m >= crate::container::SCAN_LAYOUTS_MINOR => Frame::Layouts,
            _ => Frame::Unframed,
        }
    }
}

/// Spec §8.10: a chunk: its centre, then (framed) its layout code (the lag or beam layout, plus 2
/// for a cells chunk in a 1.10 file; 4 the shot layout, 5 with cells, in a 1.12 file), then its
/// points about that centre. `choice` is the encoder's, and `src`
/// has cells when the encoder codes them (the decoder reads both).
fn code_chunk<C: Coder>(
    c: &mut C,
    centre: [f64; 3],
    frame: Frame,
    choice: Choice,
    src: Source,
) -> Result<([f64; 3], Coded), String> {
    let centre = centre.map(|v| {
        let bits = v.to_bits();
        f64::from_bits((0..64).rev().fold(0, |acc, i| acc << 1 | c.raw_bit(bits >> i & 1 != 0) as u64))
    });
    if !centre.iter().all(|c| c.is_finite()) {
        return Err(format!("centre {centre:?} is not finite"));
    }
    let layout = match choice {
        Choice::Lag(_) => Layout::Lag,
        Choice::Beams(_) => Layout::Beams,
        Choice::Shots(_) => Layout::Shots,
    };
    let cells = matches!(src, Source::Points(_, _, Some(_)));
    debug_assert!(!cells || frame >= Frame::Cells);
    debug_assert!(layout != Layout::Shots || frame == Frame::Shots);
    let code = match frame {
        Frame::Unframed => Layout::Lag as u64,
        _ => c.uint(
            &mut UIntModel::default(),
            layout as u64 + cells as u64 * if layout == Layout::Shots { 1 } else { 2 },
        ),
    };
    let most = match frame {
        Frame::Unframed | Frame::Layouts => 2,
        Frame::Cells => 4,
        Frame::Shots => 6,
    };
    let cells = matches!(code, 2 | 3 | 5);
    let unread = ShotParams { lag: 1, step: 0 };
    let coded = match (code, choice) {
        (code, _) if code >= most => Err(format!("unknown layout {code}")),
        (0 | 2, Choice::Lag(lag)) => lag::code_points(c, src, lag, cells),
        (0 | 2, _) => lag::code_points(c, src, 1, cells),
        (4 | 5, Choice::Shots(p)) => shots::code_points(c, src, p, cells),
        (4 | 5, _) => shots::code_points(c, src, unread, cells),
        (_, Choice::Beams(b)) => beams::code_points(c, src, Some(b), cells),
        (_, _) => beams::code_points(c, src, None, cells),
    };
    Ok((centre, coded?))
}

/// Codes a chunk with the encoder's `choice`; valid points cannot fail. Also returns its rings
/// (spec §10.5).
fn encode_chunk(centre: [f64; 3], src: Source, frame: Frame, choice: Choice) -> (Vec<u8>, ring_filter::Rings) {
    let mut enc = Encoder::new();
    let coded = code_chunk(&mut enc, centre, frame, choice, src);
    debug_assert!(coded.as_ref().is_ok_and(|(_, c)| Some(&c.points[..]) == src.points()), "{choice:?}");
    (enc.finish(), coded.map_or(ring_filter::Rings::Lag(1), |(_, c)| c.rings))
}

/// Codes the encoder's chunk `src` (which has cells only with `frame` [`Frame::Cells`] or later)
/// about `centre`: in the beam layout with `beams`, else in the lag layout with the reference
/// encoder's lag. Also returns the chunk's rings (spec §10.5).
pub(crate) fn encode_chunk_as(
    centre: [f64; 3],
    src: Source,
    frame: Frame,
    beams: Option<ChunkBeams>,
) -> (Vec<u8>, ring_filter::Rings) {
    let choice = match beams {
        Some(b) => Choice::Beams(b),
        None => Choice::Lag(lag::choose_lag(src.points().unwrap_or_default())),
    };
    encode_chunk(centre, src, frame, choice)
}

/// Codes the encoder's chunk `src` about `centre` in the shot layout (a 1.12 chunk) with the
/// reference encoder's parameters, from `input` (the lag and the input's azimuth differences at
/// that lag, [`input_steps`]) when given. Also returns the chunk's rings (spec §10.5).
pub(crate) fn encode_chunk_shots(
    centre: [f64; 3],
    src: Source,
    input: Option<(usize, &[f64])>,
) -> (Vec<u8>, ring_filter::Rings) {
    let params = ShotParams::choose(src.points().unwrap_or_default(), input);
    encode_chunk(centre, src, Frame::Shots, Choice::Shots(params))
}

/// Codes a chunk in the lag layout: its centre, then (`framed`, in a 1.9 file) its layout, then
/// its points about that centre, each with its quantised intensity when given. Unframed, the chunk
/// is a 1.7 chunk.
pub fn encode_chunk_lag(centre: [f64; 3], points: &[Spherical], intensity: Option<&[u16]>, framed: bool) -> Vec<u8> {
    let frame = if framed { Frame::Layouts } else { Frame::Unframed };
    encode_chunk_as(centre, Source::Points(points, intensity, None), frame, None).0
}

/// Codes a chunk of a 1.9 file in the beam layout: its centre, its layout, its table of beams,
/// then its points about that centre.
pub fn encode_chunk_beams(centre: [f64; 3], points: &[Spherical], intensity: Option<&[u16]>, b: ChunkBeams) -> Vec<u8> {
    encode_chunk_as(centre, Source::Points(points, intensity, None), Frame::Layouts, Some(b)).0
}

/// A decoded chunk: its points' positions (metres) and quantised intensities.
pub type DecodedChunk = (Vec<[f64; 3]>, Option<Vec<u16>>);

/// A file's density table where it applies to scan-order points (spec §10.3, 1.18): its counts,
/// and `room(added)`, whether the limits leave room for the points it adds to a chunk.
pub type ScanDensity<'a> = (&'a [u8], &'a (dyn Fn(u64) -> bool + Sync));

/// Decodes a chunk of `n` points at `step` of a file whose chunks are framed as `frame`, with
/// `ring` the points moved by ring filter 1 (spec §10.5; not the points of a cells chunk, which
/// are their cells) and `density` the file's density table where it applies (spec §10.3, 1.18:
/// each point followed by the copies its range bin's count adds, before the ring filter); `None`
/// when the limits leave no room for the copies; the error says what was wrong and at which
/// point.
pub fn decode_chunk(
    payload: &[u8],
    n: usize,
    intensity: bool,
    frame: Frame,
    step: f64,
    ring: Option<&ring_filter::RingFilter>,
    density: Option<ScanDensity>,
) -> Result<Option<DecodedChunk>, String> {
    let (centre, mut coded) = decode_points(payload, n, intensity, frame)?;
    if let Some((counts, room)) = density {
        let copies = copies(&coded.points, counts);
        if !room(copies.iter().map(|&c| c as u64 - 1).sum()) {
            return Ok(None);
        }
        coded = coded.expanded(&copies);
    }
    let positions = match (&coded.cells, ring) {
        (Some(cells), _) => {
            let at = centre_cell(centre, step)?;
            cells.iter().map(|&c| cell_position(at, c, step)).collect()
        }
        (None, Some(f)) => f.positions(centre, &coded.points, &coded.rings, step),
        (None, None) => coded.points.iter().map(|&p| position(centre, p, step)).collect(),
    };
    Ok(Some((positions, coded.intensity)))
}

/// Spec §10.3 (1.18): how many points each of a chunk's `points` decodes to under a density
/// table's `counts`.
pub fn copies(points: &[Spherical], counts: &[u8]) -> Vec<u8> {
    points.iter().map(|p| crate::codec::refine::scan_copies(counts, p.range)).collect()
}

/// Spec §10.3, §10.5 (1.18): a chunk's points each followed by `copies[j] - 1` copies of it, and
/// its rings with each copy in its point's ring right after it.
pub fn expand(points: &[Spherical], rings: &ring_filter::Rings, copies: &[u8]) -> (Vec<Spherical>, ring_filter::Rings) {
    let repeat =
        |v: &[Spherical]| v.iter().zip(copies).flat_map(|(p, &c)| std::iter::repeat_n(*p, c as usize)).collect();
    let rings = match rings {
        ring_filter::Rings::Lag(1) => ring_filter::Rings::Lag(1),
        // A lag's rings are the points j mod L apart: each copy in its point's.
        ring_filter::Rings::Lag(lag) => ring_filter::Rings::Beams(
            copies.iter().enumerate().flat_map(|(j, &c)| std::iter::repeat_n((j % lag) as u16, c as usize)).collect(),
        ),
        ring_filter::Rings::Beams(beam_of) => ring_filter::Rings::Beams(
            beam_of.iter().zip(copies).flat_map(|(&b, &c)| std::iter::repeat_n(b, c as usize)).collect(),
        ),
    };
    (repeat(points), rings)
}

/// The encoder's runs of consecutive duplicates (spec §8.10, §10.3, 1.18): where each run of
/// equal consecutive `keys` starts, then `keys.len()`, so run `i` is `starts[i]..starts[i + 1]`.
pub fn run_starts<T: PartialEq>(keys: &[T]) -> Vec<usize> {
    let mut starts: Vec<usize> = (0..keys.len()).filter(|&i| i == 0 || keys[i] != keys[i - 1]).collect();
    starts.push(keys.len());
    starts
}

/// A chunk's centre and points, as coded.
fn decode_points(payload: &[u8], n: usize, intensity: bool, frame: Frame) -> Result<([f64; 3], Coded), String> {
    code_chunk(&mut Decoder::new(payload), [0.0; 3], frame, Choice::Lag(1), Source::Count(n, intensity))
}

#[cfg(test)]
mod tests {
    type DecodedChunkPoints = ([f64; 3], Vec<Spherical>, Option<Vec<u16>>);
    use super::*;

    fn decode_chunk(payload: &[u8], n: usize, intensity: bool, framed: bool) -> Result<DecodedChunkPoints, String> {
        let frame = if framed { Frame::Layouts } else { Frame::Unframed };
        decode_points(payload, n, intensity, frame).map(|(centre, c)| (centre, c.points, c.intensity))
    }

    #[test]
    fn integer_sine_and_cosine_are_within_two_units_of_2_to_the_minus_30() {
        let unit = (1u64 << 30) as f64;
        for i in -5000i64..=5000 {
            // Every quadrant up to two turns, and the quadrants' edges.
            let fine = i * ((1 << 27) / 5000) + i % 7;
            for f in [fine, (i % 9) * 26_353_589 + i % 3] {
                let (s, c) = sin_cos(f);
                let t = f as f64 / (1u64 << 24) as f64;
                assert!((s as f64 - t.sin() * unit).abs() <= 2.0, "sin {f}: {s}");
                assert!((c as f64 - t.cos() * unit).abs() <= 2.0, "cos {f}: {c}");
            }
        }
    }

    #[test]
    fn cells_reconstruct_within_a_step_and_code_their_corrections() {
        let step = 0.001;
        let mut seed = 11u64;
        let mut c = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 160.0
        };
        let cells: Vec<[i64; 3]> =
            (0..4000).map(|_| [c(), c(), c() / 16.0].map(|v| (v / step).round() as i64)).collect();
        let points: Vec<Spherical> =
            cells.iter().map(|k| quantise(k.map(|v| v as f64 * step), step).unwrap()).collect();
        for (k, p) in cells.iter().zip(&points) {
            let (at, fraction) = reconstruct_cell(*p);
            assert!((0..3).all(|a| (at[a] - k[a]).abs() <= 1), "{k:?} -> {at:?}");
            assert!(fraction.iter().all(|f| (-128..128).contains(f)));
        }
        let src = Source::Points(&points, None, Some(&cells));
        let bytes = encode_chunk_as([0.0; 3], src, Frame::Cells, None).0;
        let (_, back) = decode_points(&bytes, points.len(), false, Frame::Cells).unwrap();
        assert_eq!(back.cells, Some(cells.clone()));
        // A 1.9 reader knows no cells: layout 2 is unknown to it.
        let err = decode_points(&bytes, points.len(), false, Frame::Layouts).unwrap_err();
        assert!(err.contains("unknown layout 2"), "{err}");
        let err = decode_points(&bytes[..bytes.len() / 2], points.len(), false, Frame::Cells).unwrap_err();
        assert!(err.contains("the payload ends within point"), "{err}");
    }

    #[test]
    fn runs_of_duplicates_expand_into_their_rings() {
        assert_eq!(run_starts(&[3, 3, 5, 3, 3, 3]), [0, 2, 3, 6]);
        assert_eq!(run_starts::<u8>(&[]), [0]);
        let p = |range| Spherical { range, elevation: 1, azimuth: 2 };
        let points = [p(10), p(11), p(12)];
        let copies = [2, 1, 3];
        let (expanded, rings) = expand(&points, &ring_filter::Rings::Lag(1), &copies);
        assert_eq!(expanded.iter().map(|s| s.range).collect::<Vec<_>>(), [10, 10, 11, 12, 12, 12]);
        assert_eq!(rings, ring_filter::Rings::Lag(1));
        // Lag 2: points 0 and 2 one ring, point 1 the other; each copy in its point's.
        let (_, rings) = expand(&points, &ring_filter::Rings::Lag(2), &copies);
        assert_eq!(rings, ring_filter::Rings::Beams(vec![0, 0, 1, 0, 0, 0]));
        let (_, rings) = expand(&points, &ring_filter::Rings::Beams(vec![4, 7, 4]), &copies);
        assert_eq!(rings, ring_filter::Rings::Beams(vec![4, 4, 7, 4, 4, 4]));
    }

    #[test]
    fn angle_bits_keeps_one_unit_of_angle_under_one_step_of_arc() {
        for range in 0..5000i64 {
            let k = angle_bits(range);
            assert!(range < 1 << k, "range {range}");
            assert!(k == 0 || range + 1 > 1 << (k - 1), "k is the smallest: {range}");
        }
        assert_eq!(angle_bits(MAX_RANGE), FINE_BITS);
    }

    #[test]
    fn quantised_points_lie_within_half_a_step_of_range_and_of_arc() {
        let step = 0.01;
        let mut seed = 7u64;
        for i in 0..40000 {
            // Half of them within 10 steps of the origin, where the angles are coarsest.
            let scale = if i % 2 == 0 { 160.0 } else { 20.0 * step };
            let mut c = || {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * scale
            };
            let p = [c(), c(), c() / 8.0];
            let q = position([0.0; 3], quantise(p, step).unwrap(), step);
            let err = (0..3).map(|a| (q[a] - p[a]).powi(2)).sum::<f64>().sqrt();
            assert!(err <= step * 3f64.sqrt() / 2.0 + 1e-9, "{p:?} -> {q:?}: {err}");
        }
    }

    /// A 16-beam sensor in a 10 x 14 m room, 600 shots a turn: ring after ring, or column after
    /// column (all beams of one azimuth, then the next, as Velodyne fires them).
    fn room(column_major: bool) -> Vec<Spherical> {
        let shots: Vec<(usize, f64)> = (0..if column_major { 600 } else { 16 })
            .flat_map(|outer| {
                (0..if column_major { 16 } else { 600 }).map(move |inner| {
                    if column_major {
                        (inner, outer as f64)
                    } else {
                        (outer, inner as f64)
                    }
                })
            })
            .collect();
        room_shots(&shots).iter().map(|&p| quantise(p, 0.01).unwrap()).collect()
    }

    /// The points (metres) of shots `(beam, column)` of a 16-beam sensor in a 10 x 14 m room, 600
    /// columns a turn.
    fn room_shots(shots: &[(usize, f64)]) -> Vec<[f64; 3]> {
        let shot = |beam: usize, col: f64| {
            let (e, a) = ((-15.0 + 2.0 * beam as f64).to_radians(), col * std::f64::consts::TAU / 600.0);
            let dir = [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()];
            // Distance to the walls at x = ±5, y = ±7, floor z = -1.8, ceiling z = 1.2.
            let t = [5.0, 7.0, if dir[2] < 0.0 { 1.8 } else { 1.2 }]
                .iter()
                .zip(&dir)
                .map(|(h, d)| if d.abs() > 1e-9 { h / d.abs() } else { f64::INFINITY })
                .fold(f64::INFINITY, f64::min);
            dir.map(|d| d * t)
        };
        shots.iter().map(|&(b, c)| shot(b, c)).collect()
    }

    #[test]
    fn staggered_firing_with_dropped_and_dual_returns_codes_by_beam() {
        // Beams fire in the order 0, 8, 1, 9, ..., the odd ones a third of a column late; every
        // 7th return is dropped and every 5th column's beams return twice.
        let mut shots = Vec::new();
        for col in 0..600 {
            for i in 0..16 {
                let beam = i / 2 + 8 * (i % 2);
                let shot = (beam, col as f64 + if beam % 2 == 1 { 1.0 / 3.0 } else { 0.0 });
                if (col * 16 + i) % 7 != 3 {
                    shots.push(shot);
                    if col % 5 == 0 {
                        shots.push(shot);
                    }
                }
            }
        }
        let positions = room_shots(&shots);
        let beams = sensor::find(&positions, [0.0; 3]).unwrap();
        assert_eq!(beams.elevations.len(), 16);
        let firing: Vec<i64> = (0..16).map(|i| (i / 2 + 8 * (i % 2)) as i64).collect();
        let expected: Vec<i64> = firing
            .iter()
            .map(|&b| ((-15.0 + 2.0 * b as f64).to_radians() * (1u64 << 24) as f64).round() as i64)
            .collect();
        // In firing order, from the first point's beam, each within 2^-24 rad of the truth.
        for (got, want) in beams.elevations.iter().zip(&expected) {
            assert!((got - want).abs() <= 1, "{:?} vs {expected:?}", beams.elevations);
        }
        let points: Vec<Spherical> = positions.iter().map(|&p| quantise(p, 0.01).unwrap()).collect();
        let by_beams = encode_chunk_beams([0.0; 3], &points, None, beams.chunk(0, points.len()));
        let by_lag = encode_chunk_lag([0.0; 3], &points, None, true);
        // By beam, under half the bytes of the lag layout (which finds no fixed lag here).
        assert!(by_beams.len() * 2 < by_lag.len(), "{} vs {} bytes", by_beams.len(), by_lag.len());
        let intensity: Vec<u16> = (0..points.len()).map(|i| (i % 40) as u16).collect();
        let with = encode_chunk_beams([0.0; 3], &points, Some(&intensity), beams.chunk(0, points.len()));
        let (_, back, values) = decode_chunk(&with, points.len(), true, true).unwrap();
        assert_eq!((back, values), (points.clone(), Some(intensity)));
        let (_, back, _) = decode_chunk(&by_lag, points.len(), false, true).unwrap();
        assert_eq!(back, points);
        let err = decode_chunk(&by_beams[..by_beams.len() / 2], points.len(), false, true).unwrap_err();
        assert!(err.contains("the payload ends within point"), "{err}");
    }

    /// A 16-beam room scanned ring after ring as KITTI's HDL-64E files are: 1200 shots a turn,
    /// two shots a point and one about every seventh, and returns dropped at random (one in 11).
    fn skipping_rings() -> Vec<[f64; 3]> {
        let mut seed = 5u64;
        let mut shots = Vec::new();
        for beam in 0..16 {
            let (mut shot, mut i) = (beam % 3, 0);
            while shot < 1200 {
                seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                if (seed >> 33) % 11 != 0 {
                    shots.push((beam, shot as f64 / 2.0));
                }
                shot += if i % 7 == 6 { 1 } else { 2 };
                i += 1;
            }
        }
        room_shots(&shots)
    }

    #[test]
    fn the_shot_layout_round_trips_skipped_shots_and_dropped_returns() {
        let positions = skipping_rings();
        for step in [0.001, 0.01] {
            let points: Vec<Spherical> = positions.iter().map(|&p| quantise(p, step).unwrap()).collect();
            let intensity: Vec<u16> = (0..points.len()).map(|i| (i * 7 % 90) as u16).collect();
            let lag = lag::choose_lag(&points);
            let input = input_steps(&positions, [0.0; 3], lag);
            let params = ShotParams::choose(&points, Some((lag, &input)));
            // Half the median azimuth difference: one shot, 2π / 1200 rad.
            let shot = std::f64::consts::TAU / 1200.0 * (1u64 << FINE_BITS) as f64;
            assert!((params.step as f64 - shot).abs() < 0.01 * shot, "{params:?} vs {shot}");
            let src = Source::Points(&points, Some(&intensity), None);
            let by_shots = encode_chunk_shots([0.0; 3], src, Some((lag, &input))).0;
            let by_lag = encode_chunk_as([0.0; 3], src, Frame::Layouts, None).0;
            // Measured (with the intensities): 10 206 against 11 339 bytes at 1 mm.
            assert!(by_shots.len() < by_lag.len(), "step {step}: {} vs {} bytes", by_shots.len(), by_lag.len());
            // The decoder's state (shot-count runs, the running elevation) follows the encoder's.
            let (_, back) = decode_points(&by_shots, points.len(), true, Frame::Shots).unwrap();
            assert_eq!((back.points, back.intensity), (points.clone(), Some(intensity.clone())));
            // The encoder's own step (from the quantised points) decodes too.
            let own = encode_chunk_shots([0.0; 3], src, None).0;
            assert_eq!(decode_points(&own, points.len(), true, Frame::Shots).unwrap().1.points, points);
            // Every truncation is an error, never a panic.
            for len in 0..by_shots.len() {
                assert!(decode_points(&by_shots[..len], points.len(), true, Frame::Shots).is_err(), "{len}");
            }
        }
    }

    #[test]
    fn a_shot_chunk_with_cells_gives_its_cells_back() {
        let step = 0.001;
        let cells: Vec<[i64; 3]> = skipping_rings().iter().map(|p| p.map(|v| (v / step).round() as i64)).collect();
        let points: Vec<Spherical> =
            cells.iter().map(|k| quantise(k.map(|v| v as f64 * step), step).unwrap()).collect();
        let bytes = encode_chunk_shots([0.0; 3], Source::Points(&points, None, Some(&cells)), None).0;
        let (_, back) = decode_points(&bytes, points.len(), false, Frame::Shots).unwrap();
        assert_eq!((back.points, back.cells), (points.clone(), Some(cells)));
        // A 1.10 or 1.11 reader (cells, no shot layout) knows no layout 5.
        let err = decode_points(&bytes, points.len(), false, Frame::Cells).unwrap_err();
        assert!(err.contains("unknown layout 5"), "{err}");
    }

    /// A shot-layout chunk's centre (zero), layout code and parameters as given, then nothing.
    fn shot_header(layout: u64, lag_less_one: u64, step: i64, source: u64) -> Vec<u8> {
        let mut e = Encoder::new();
        (0..192).for_each(|_| {
            e.raw_bit(false);
        });
        e.uint(&mut UIntModel::default(), layout);
        e.uint(&mut UIntModel::default(), lag_less_one);
        e.int(&mut IntModel::default(), step);
        e.uint(&mut UIntModel::default(), source);
        e.finish()
    }

    #[test]
    fn hostile_shot_parameters_are_errors_that_name_them() {
        let err = |bytes: &[u8], frame| decode_points(bytes, 10, false, frame).unwrap_err();
        assert!(err(&shot_header(4, 0, 1000, 0), Frame::Cells).contains("unknown layout 4"));
        assert!(err(&shot_header(6, 0, 1000, 0), Frame::Shots).contains("unknown layout 6"));
        assert!(err(&shot_header(4, 1 << 16, 1000, 0), Frame::Shots).contains("lag 65537 is over 65536"));
        let e = err(&shot_header(4, 0, (1 << 26) + 1, 0), Frame::Shots);
        assert!(e.contains("shot step 67108865 is outside ±2^26"), "{e}");
        assert!(err(&shot_header(5, 0, 1000, 2), Frame::Shots).contains("unknown elevation source 2"));
        // The parameters and no point: the payload ends within point 0.
        assert!(err(&shot_header(4, 0, 1000, 1), Frame::Shots).contains("the payload ends within point 0"));
        // Cut within the parameters: the error says so (or, before them, within the centre).
        let whole = shot_header(4, 0, 123_456, 1);
        for len in 0..whole.len() {
            assert!(decode_points(&whole[..len], 10, false, Frame::Shots).is_err(), "{len}");
        }
        // Shot steps whose angle is over 2^27 units: an error at the point.
        let mut e = Encoder::new();
        (0..192).for_each(|_| {
            e.raw_bit(false);
        });
        e.uint(&mut UIntModel::default(), 4);
        e.uint(&mut UIntModel::default(), 0);
        e.int(&mut IntModel::default(), 1 << 20);
        e.uint(&mut UIntModel::default(), 0);
        e.int(&mut IntModel::default(), 100); // the range residual of point 0
        e.int(&mut IntModel::default(), 1 << 8); // its shot steps: 2^28 units
        let e = decode_points(&e.finish(), 10, false, Frame::Shots).unwrap_err();
        assert!(e.contains("point 0: 256 shot steps of 1048576 is over 2^27"), "{e}");
    }

    fn lag_chunk(points: &[Spherical], lag: usize) -> Vec<u8> {
        encode_chunk([0.0; 3], Source::Points(points, None, None), Frame::Unframed, Choice::Lag(lag)).0
    }

    #[test]
    fn the_lag_follows_the_sensors_order() {
        // Measured: 3 935 bytes ring after ring; column after column 3 137 with lag 16 and
        // 11 473 with lag 1.
        let (rings, columns) = (room(false), room(true));
        assert_eq!(lag::choose_lag(&rings), 1);
        assert_eq!(lag::choose_lag(&columns), 16);
        let ring_bytes = encode_chunk_lag([0.0; 3], &rings, None, false).len();
        let column_bytes = encode_chunk_lag([0.0; 3], &columns, None, false).len();
        let column_lag_1 = lag_chunk(&columns, 1).len();
        assert!((column_bytes as f64) < 1.15 * ring_bytes as f64, "{column_bytes} vs {ring_bytes}");
        assert!(column_lag_1 as f64 > 1.3 * column_bytes as f64, "{column_lag_1} vs {column_bytes}");
        let (_, back, _) =
            decode_chunk(&encode_chunk_lag([0.0; 3], &columns, None, false), columns.len(), false, false).unwrap();
        assert_eq!(back, columns);
    }

    #[test]
    fn chunks_round_trip_and_reject_truncation() {
        let step = 0.02;
        let points: Vec<Spherical> = (0..3000)
            .map(|i| {
                let a = i as f64 * 0.003;
                let r = 10.0 + (i % 97) as f64 * 0.05;
                quantise([r * a.cos(), r * a.sin(), -1.7 + (i / 1000) as f64 * 0.3], step).unwrap()
            })
            .collect();
        let intensity: Vec<u16> = (0..3000).map(|i| (i * 37 % 256) as u16).collect();
        let bytes = encode_chunk_lag([0.0; 3], &points, Some(&intensity), false);
        let (_, back, values) = decode_chunk(&bytes, points.len(), true, false).unwrap();
        assert_eq!(back, points);
        assert_eq!(values.unwrap(), intensity);
        let (_, back, values) =
            decode_chunk(&encode_chunk_lag([0.0; 3], &points, None, false), points.len(), false, false).unwrap();
        assert_eq!((back, values), (points.clone(), None));
        let err = decode_chunk(&bytes[..bytes.len() / 2], points.len(), true, false).unwrap_err();
        assert!(err.contains("the payload ends within point"), "{err}");
    }
}
