//! The beam layout of a scan chunk (spec §8.10.1, 1.9): a table of the sensor's beams in firing
//! order, then each point's beam as a step through that order (1: the next beam fires, 0: the same
//! beam again, ring after ring or a second return, more: returns dropped), its azimuth as a whole
//! number of shot steps past the same beam's previous shot plus a residual, its range from that
//! shot and its elevation from the beam's table entry or from that shot. A file written column
//! after column, with dropped returns, staggered firing or dual returns, then predicts each point
//! from its own beam as a ring-major file does.

use super::{
    class, fine, point_from, to_grid, ChunkBeams, Coded, Intensities, Source, Spherical, CLASSES, FINE_BITS,
    MAX_FINE_ANGLE,
};
use crate::entropy::{Coder, Cost, IntModel, UIntModel};

/// Most beams a chunk's table holds.
pub const MAX_BEAMS: usize = 256;
/// Largest |n · s| (fine units) of a point's whole shot steps: two turns at most.
const MAX_STEPS_ANGLE: i64 = 1 << 27;
/// Beam-step contexts, per beam of the previous point: whether that point's beam step was 0 (a
/// second return follows a first, a ring a ring) times the step after that beam's point before
/// (0, 1, 2, 3 or more: a beam that had no return last time is likely to have none again).
const BEAM_CONTEXTS: usize = 8;
/// Shot-step contexts: the previous point's |shot steps| (0, 1, 2 or more) times whether this
/// point's beam is the previous point's.
const STEP_CONTEXTS: usize = 6;

/// Where the elevation of a beam's point is predicted from (spec §8.10.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ElevationSource {
    /// The beam's table entry: a sensor whose file gives each beam one elevation.
    Table = 0,
    /// The same beam's previous shot (its table entry for the beam's first point): a sensor
    /// whose beams' elevations vary with range (beams that do not start at the centre).
    PreviousShot = 1,
}

/// The models of a beam-layout chunk.
struct Models {
    elevations: IntModel,
    azimuth_step: IntModel,
    elevation_source: UIntModel,
    beam: Vec<UIntModel>,
    steps: Vec<IntModel>,
    range: Vec<IntModel>,
    elevation: Vec<IntModel>,
    azimuth: Vec<IntModel>,
}

impl Models {
    fn new(beams: usize) -> Models {
        Models {
            elevations: IntModel::default(),
            azimuth_step: IntModel::default(),
            elevation_source: UIntModel::default(),
            beam: vec![UIntModel::default(); BEAM_CONTEXTS * beams],
            steps: vec![IntModel::default(); STEP_CONTEXTS],
            range: vec![IntModel::default(); CLASSES],
            elevation: vec![IntModel::default(); CLASSES],
            azimuth: vec![IntModel::default(); CLASSES],
        }
    }
}

/// What the coder carries from point to point: per beam its last shot and the classes of that
/// shot's residuals, and the previous point's beam, beam step and shot steps.
struct State {
    last: Vec<Option<Spherical>>,
    classes: Vec<[usize; 3]>,
    /// Per beam: the beam step after its last point (at most 3).
    after: Vec<usize>,
    previous: Option<Spherical>,
    beam: usize,
    beam_step: usize,
    shot_steps: i64,
}

impl State {
    fn new(beams: usize) -> State {
        State {
            last: vec![None; beams],
            classes: vec![[0; 3]; beams],
            after: vec![1; beams],
            previous: None,
            beam: 0,
            beam_step: 0,
            shot_steps: 0,
        }
    }

    fn beam_context(&self) -> usize {
        self.beam * BEAM_CONTEXTS + usize::from(self.beam_step == 0) * 4 + self.after[self.beam]
    }

    fn step_context(&self, beam_step: usize) -> usize {
        (self.shot_steps.unsigned_abs().min(2) as usize) * 2 + usize::from(beam_step == 0)
    }

    /// The prediction (range, fine elevation, fine azimuth before the shot steps) of a point of
    /// `beam`, and whether that beam has a previous shot (then the shot steps are coded).
    fn predict(&self, beam: usize, table: &[i64], source: ElevationSource) -> ((i64, i64, i64), bool) {
        match self.last[beam] {
            Some(p) => {
                let (e, a) = fine(&p);
                let e = if source == ElevationSource::Table { table[beam] } else { e };
                ((p.range, e, a), true)
            }
            None => {
                let (r, a) = self.previous.map_or((0, 0), |p| (p.range, fine(&p).1));
                ((r, table[beam], a), false)
            }
        }
    }

    fn update(&mut self, beam: usize, beam_step: usize, shot_steps: i64, p: Spherical, d: [i64; 3]) {
        self.after[self.beam] = beam_step.min(3);
        self.last[beam] = Some(p);
        self.classes[beam] = d.map(class);
        self.previous = Some(p);
        (self.beam, self.beam_step, self.shot_steps) = (beam, beam_step, shot_steps);
    }
}

/// The whole shot steps from `from` (fine units) nearest to `to`, within [`MAX_STEPS_ANGLE`].
fn shot_steps(from: i64, to: i64, step: i64) -> i64 {
    if step == 0 {
        return 0;
    }
    let n = ((to - from) as f64 / step as f64).round() as i64;
    n.clamp(-MAX_STEPS_ANGLE / step.abs(), MAX_STEPS_ANGLE / step.abs())
}

/// The reference encoder's elevation source: the one whose elevation residuals over the chunk
/// have the fewer significant bits.
fn choose_elevation_source(points: &[Spherical], b: ChunkBeams) -> ElevationSource {
    let mut last: Vec<Option<i64>> = vec![None; b.elevations.len()];
    let (mut table, mut previous) = (0u64, 0u64);
    let bits = |v: i64| u64::from(64 - v.unsigned_abs().leading_zeros());
    for (p, &beam) in points.iter().zip(b.beam_of) {
        let k = super::angle_bits(p.range);
        let t = b.elevations[beam as usize];
        table += bits(p.elevation - to_grid(t, k));
        previous += bits(p.elevation - to_grid(last[beam as usize].unwrap_or(t), k));
        last[beam as usize] = Some(fine(p).0);
    }
    if previous < table {
        ElevationSource::PreviousShot
    } else {
        ElevationSource::Table
    }
}

/// The reference encoder's shot steps for point `p` of a beam whose previous shot's azimuth is
/// `from` (fine units), azimuth step `step`: the nearest whole number of steps, or where the
/// azimuth's unit is coarser than a shot step (near points, where several step counts give the
/// same azimuth) the cheapest pair of step count and residual with the models as they are.
fn choose_shot_steps(m: &mut Models, contexts: (usize, usize), p: &Spherical, from: i64, step: i64, last: i64) -> i64 {
    let k = super::angle_bits(p.range);
    let nearest = shot_steps(from, fine(p).1, step);
    if 8 << (FINE_BITS - k) <= step.abs() {
        return nearest;
    }
    let bound = MAX_STEPS_ANGLE / step.abs().max(1);
    let mut tried = [nearest, nearest - 1, nearest + 1, last, 1];
    tried.sort_unstable();
    let (mut best, mut n) = (f64::INFINITY, nearest);
    for (i, &v) in tried.iter().enumerate() {
        if (i > 0 && tried[i - 1] == v) || v.abs() > bound {
            continue;
        }
        let residual = p.azimuth - to_grid(from + v * step, k);
        let bits = Cost::of(|co| co.int(&mut m.steps[contexts.0], v))
            + Cost::of(|co| co.int(&mut m.azimuth[contexts.1], residual));
        if bits < best {
            (best, n) = (bits, v);
        }
    }
    n
}

/// Codes the points of a chunk after its centre and layout: its table of beams, then each point
/// with its beam and its quantised intensity when the source has them. `b` is the encoder's beams
/// (`None` when decoding: the table is read). Returns the points and intensities coded; the error
/// says what was wrong and at which point.
pub(crate) fn code_points<C: Coder>(
    c: &mut C,
    src: Source,
    b: Option<ChunkBeams>,
    cells: bool,
) -> Result<Coded, String> {
    let b = b.unwrap_or(ChunkBeams { elevations: &[], azimuth_step: 0, beam_of: &[] });
    let count = c.uint(&mut UIntModel::default(), (b.elevations.len() as u64).saturating_sub(1)).saturating_add(1);
    if count > MAX_BEAMS as u64 {
        return Err(format!("{count} beams is over {MAX_BEAMS}"));
    }
    let count = count as usize;
    debug_assert!(src.points().is_none() || (count == b.elevations.len() && b.beam_of.len() == src.len()));
    let mut m = Models::new(count);
    let mut table = Vec::with_capacity(count);
    let mut previous = 0i64;
    for i in 0..count {
        let delta = c.int(&mut m.elevations, b.elevations.get(i).map_or(0, |e| e - previous));
        let e = previous.checked_add(delta).filter(|e| e.unsigned_abs() <= MAX_FINE_ANGLE as u64);
        let Some(e) = e else {
            return Err(format!("beam {i}: elevation outside ±2^26 units of 2^-24 rad"));
        };
        table.push(e);
        previous = e;
    }
    let step = c.int(&mut m.azimuth_step, b.azimuth_step);
    if step.unsigned_abs() > MAX_FINE_ANGLE as u64 {
        return Err(format!("azimuth step {step} is outside ±2^26"));
    }
    let source = src.points().map_or(ElevationSource::Table, |p| choose_elevation_source(p, b));
    let source = match c.uint(&mut m.elevation_source, source as u64) {
        0 => ElevationSource::Table,
        1 => ElevationSource::PreviousShot,
        other => return Err(format!("unknown elevation source {other}")),
    };
    if c.overrun() {
        return Err("the payload ends within the beam table".into());
    }
    let mut out = Coded::with_capacity(&src, cells);
    let mut beam_of = Vec::with_capacity(src.len());
    let mut intensities = Intensities::new(count);
    let mut s = State::new(count);
    for j in 0..src.len() {
        let p = src.point(j);
        let to = b.beam_of.get(j).map_or(0, |&v| v as usize);
        let beam_step = c.uint(&mut m.beam[s.beam_context()], ((to + count - s.beam) % count) as u64);
        if beam_step >= count as u64 {
            return Err(format!("point {j}: beam step {beam_step} is not below the {count} beams"));
        }
        let beam_step = beam_step as usize;
        let beam = (s.beam + beam_step) % count;
        let ((pr, pe, mut pa), has_shot) = s.predict(beam, &table, source);
        let classes = s.classes[beam];
        let mut n = 0;
        if has_shot {
            let contexts = (s.step_context(beam_step), classes[2]);
            let chosen = match src {
                Source::Points(..) => choose_shot_steps(&mut m, contexts, &p, pa, step, s.shot_steps),
                Source::Count(..) => 0,
            };
            n = c.int(&mut m.steps[contexts.0], chosen);
            if n.checked_mul(step).is_none_or(|v| v.unsigned_abs() > MAX_STEPS_ANGLE as u64) {
                return Err(format!("point {j}: {n} shot steps of {step} is over 2^27 units of 2^-24 rad"));
            }
            pa += n * step;
        }
        let k = super::angle_bits(p.range);
        let d = [
            c.int(&mut m.range[classes[0]], p.range - pr),
            c.int(&mut m.elevation[classes[1]], p.elevation - to_grid(pe, k)),
            c.int(&mut m.azimuth[classes[2]], p.azimuth - to_grid(pa, k)),
        ];
        let point = point_from((pr, pe, pa), d).map_err(|e| format!("point {j}: {e}"))?;
        out.push(c, &src, j, point, |c| intensities.code(c, beam, src.intensity(j), d[0]))?;
        beam_of.push(beam as u16);
        s.update(beam, beam_step, n, point, d);
    }
    out.rings = super::ring_filter::Rings::Beams(beam_of);
    Ok(out)
}
