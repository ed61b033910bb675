//! pct-enc's rules from its flags to [`EncodeOptions`], and its notes on what a file does not keep:
//! shared with the Python binding (python/src/options.rs), so that the same options make the same
//! bytes and the same messages.

use pct::codec::{EncodeError, EncodeOptions};
use pct::container::version::{features_allowed, Feature};
use pct::PointCloud;
use std::path::PathBuf;

/// The flags of pct-enc that choose the encoder's options, parsed (`--voxel-size` into metres).
#[derive(Debug, Clone, Default)]
pub struct EncodeChoices {
    pub precision: f64,
    /// No precision was asked for: a LAS/LAZ input is coded at its own scale (exact, spec §8.11),
    /// other inputs at `precision`.
    pub precision_from_las_scale: bool,
    pub direct: bool,
    pub voxel_size: Option<[f64; 3]>,
    pub merge_duplicates: bool,
    pub no_refine: bool,
    pub no_intensity: bool,
    pub no_classification: bool,
    pub no_returns: bool,
    pub no_flags: bool,
    pub no_colour: bool,
    pub no_scan: bool,
    /// `--keep-order`: the decoded points in the input's order (scan order for a sweep it can
    /// code, the records layout for any other input).
    pub keep_order: bool,
    pub no_learned: bool,
    pub threads: usize,
    pub code_len: Option<usize>,
    pub model: Option<PathBuf>,
}

/// The minor version of `--max-version 1.N`: the newest when not given.
pub fn max_minor(max_version: Option<&str>) -> Result<u16, String> {
    let newest = pct::container::raw::VERSION_MINOR;
    match max_version {
        None => Ok(newest),
        Some(v) => v
            .strip_prefix("1.")
            .and_then(|m| m.parse::<u16>().ok())
            .filter(|m| (1..=newest).contains(m))
            .ok_or_else(|| format!("--max-version {v}: expected 1.1 to 1.{newest}")),
    }
}

/// The options every input of a run shares, checked once before the first is read.
pub struct Settings {
    pub max_minor: u16,
    /// The encoder's options, but for each input's `source_format`.
    pub opts: EncodeOptions,
    /// What they were made of.
    pub choices: EncodeChoices,
}

/// Why [`Settings::new`] failed: a model that could not be loaded (from the file of `--model`),
/// or another bad option.
pub enum SettingsError {
    Model(PathBuf, String),
    Usage(String),
}

impl From<SettingsError> for String {
    fn from(e: SettingsError) -> String {
        match e {
            SettingsError::Model(_, e) | SettingsError::Usage(e) => e,
        }
    }
}

impl Settings {
    /// pct-enc's options for `c`, writing no newer version than 1.`max_minor`.
    pub fn new(c: &EncodeChoices, max_minor: u16) -> Result<Settings, SettingsError> {
        let allowed = features_allowed(max_minor);
        // The learned transform only when asked for: with refinement filter 3 (the default) direct
        // coding is ahead of it at every step on KITTI val and Ouster (doc/learned.md). Without
        // refinement it still wins at coarse steps when duplicates are kept, so it is offered there.
        let code_len = c.code_len.or_else(|| {
            (!c.direct
                && !c.no_learned
                && !c.merge_duplicates
                && (c.no_refine || !allowed.contains(Feature::Refinement))
                && c.precision >= pct::codec::LEARNED_DEFAULT_MIN_STEP)
                .then_some(pct::codec::LEARNED_DEFAULT_CODE_LEN)
        });
        let learned = match (&c.model, code_len) {
            (Some(path), _) => Some(super::load_model(path).map_err(|e| SettingsError::Model(path.clone(), e))?),
            (None, Some(l)) => Some(super::embedded_model(l).map_err(SettingsError::Usage)?),
            (None, None) => None,
        };
        let opts = EncodeOptions {
            step: c.precision,
            voxel_size: c.voxel_size,
            intensity: !c.no_intensity,
            threads: c.threads,
            learned,
            merge_duplicates: c.merge_duplicates,
            refine: (!c.no_refine).then_some(pct::codec::DEFAULT_REFINE_FILTER),
            classification: !c.no_classification,
            returns: !c.no_returns,
            flags: !c.no_flags,
            colour: !c.no_colour,
            scan: !c.no_scan,
            keep_order: c.keep_order.then_some(true),
            las_fields: true,
            trained: !c.no_learned,
            ..EncodeOptions::default()
        }
        .within(allowed);
        if c.keep_order && !allowed.contains(Feature::Records) {
            let since = Feature::Records.since();
            return Err(SettingsError::Usage(format!(
                "--keep-order needs the records layout for what scan order cannot code, which came with \
                 format 1.{since}: not with --max-version 1.{max_minor}"
            )));
        }
        // The voxel in steps, checked as the encoder will, naming the option the user set.
        let max = pct::container::MAX_VOXEL_CELLS;
        for size in opts.voxel_metres() {
            let cells = (size / c.precision).round();
            if !(1.0..=f64::from(max)).contains(&cells) {
                return Err(SettingsError::Usage(match c.voxel_size {
                    Some(_) => format!(
                        "--voxel-size {size} m is {cells} steps of --precision {} m; it must be 1 to {max} steps",
                        c.precision
                    ),
                    None => format!(
                        "--precision {} m is coarser than the voxel ({size} m), which must be 1 to {max} steps; \
                         give a precision of at most {size} m, or a --voxel-size",
                        c.precision
                    ),
                }));
            }
        }
        Ok(Settings { max_minor, opts, choices: c.clone() })
    }

    /// The attributes of the input that the file does not keep, in one line; for LAS/LAZ input
    /// also what is kept, every time: an archive that silently lost attributes would be found out
    /// too late.
    pub fn attributes_note(&self, cloud: &PointCloud) -> Option<String> {
        let (opts, c) = (&self.opts, &self.choices);
        let older = format!("--max-version 1.{}", self.max_minor);
        let reason = |flag: bool, name: &str| if flag { format!("--no-{name}") } else { older.clone() };
        let (classes, flags) = (reason(c.no_classification, "classification"), reason(c.no_flags, "flags"));
        let flagged = "classification flags";
        // (name in the LAS note, in the other, the input has it, the file keeps it, why not)
        let kinds = [
            ("intensity", "intensities", cloud.intensity.is_some(), opts.intensity, "--no-intensity".to_string()),
            ("classification", "classes", cloud.classification.is_some(), opts.classification, classes),
            ("returns", "returns", cloud.returns.is_some(), opts.returns, reason(c.no_returns, "returns")),
            (flagged, flagged, cloud.flags.is_some(), opts.flags, flags),
            ("colour", "colours", cloud.colour.is_some(), opts.colour, reason(c.no_colour, "colour")),
        ];
        let (mut kept, mut lost, mut plural, mut why) = (String::new(), String::new(), Vec::new(), Vec::new());
        for (what, what_plural, has, keeps, reason) in kinds {
            if has && keeps {
                kept.push_str(&format!("{what}, "));
            } else if has {
                lost.push_str(&format!("{what}, "));
                plural.push(what_plural);
                if !why.contains(&reason) {
                    why.push(reason);
                }
            }
        }
        if cloud.las.is_some() {
            if !(self.opts.las_fields && cloud.las_fields.is_some()) {
                let why = match self.opts.las_fields {
                    true => "the input gave only the header with the points".to_string(),
                    false => older.clone(),
                };
                return Some(format!(
                    "positions, {kept}the LAS header and its VLRs are kept; the points' other LAS attributes ({lost}GPS \
                     time, scan angle, user data, point source, extra bytes) are not ({why})"
                ));
            }
            let not = match lost.strip_suffix(", ") {
                Some(lost) => format!("; the points' {lost} are not ({})", why.join(", ")),
                None => String::new(),
            };
            return Some(format!(
                "positions, {kept}every other field of each LAS point record (GPS time, scan angle, user data, \
                 point source id, scan flags, NIR, wave packets, extra bytes), the LAS header and its VLRs are \
                 kept{not}"
            ));
        }
        let (last, rest) = plural.split_last()?;
        let lost = if rest.is_empty() { last.to_string() } else { format!("{} and {last}", rest.join(", ")) };
        Some(format!("the points' {lost} are not kept ({})", why.join(", ")))
    }

    /// The encoder's options for an input of header format code `source_format` (spec §3).
    pub fn options(&self, source_format: u8) -> EncodeOptions {
        EncodeOptions { source_format, ..self.opts.clone() }
    }

    /// The options for `cloud`: [`Self::options`], on the grid of a LAS/LAZ input's own scale
    /// when no precision was asked for, with a note that says so.
    pub fn options_for(&self, cloud: &PointCloud, source_format: u8) -> (EncodeOptions, Option<String>) {
        let opts = self.options(source_format);
        match cloud.las.as_ref().filter(|_| self.choices.precision_from_las_scale) {
            Some(las) => {
                let step = las.finest_scale();
                let note =
                    format!("coded at the tile's own scale, {step} m, without loss (--precision for a coarser grid)");
                (EncodeOptions { step, ..opts }, Some(note))
            }
            None => (opts, None),
        }
    }
}

/// An encoding error, with the option to change where one helps.
pub fn encode_error(e: &EncodeError) -> String {
    match e {
        EncodeError::TooLarge { .. } => super::with_hint(e.to_string(), "raise --precision or --voxel-size"),
        _ => e.to_string(),
    }
}

/// What the file does to the input's order of points, where it says so in its header: a file in
/// the sensor's order (spec §8.10.3) does not keep it.
pub fn order_note(h: &pct::container::Header) -> Option<String> {
    (h.partition == pct::container::PARTITION_SCAN_SENSOR_ORDER).then(|| {
        "points coded in their sensor's order (beam after beam, each by azimuth: spec §8.10.3), which costs less \
         here than the input's order; --keep-order keeps the input's"
            .to_string()
    })
}

/// What the file's intensity quantiser (spec §8.4: `intensity_min`, `intensity_step`) does to the
/// input's intensities: non-finite ones, and values it does not keep exactly.
pub fn intensity_notes(intensity: &[f32], h: &pct::container::Header) -> Vec<String> {
    let mut notes = Vec::new();
    let (lo, step) = (h.intensity_min, h.intensity_step);
    // Spec §10: q = round((v - min) / step) clamped to 16 bits, decoded as f32(min + q * step);
    // a non-finite value is coded as q = 0.
    let decoded = |v: f32| {
        let q = if v.is_finite() { ((f64::from(v) - lo) / step).round().clamp(0.0, 65535.0) } else { 0.0 };
        (lo + q * step) as f32
    };
    let non_finite = intensity.iter().filter(|v| !v.is_finite()).count();
    if non_finite > 0 {
        notes.push(format!("{non_finite} intensities are NaN or infinite: they are coded as {}", decoded(f32::NAN)));
    }
    let finite = || intensity.iter().copied().filter(|v| v.is_finite());
    let max_error = finite().map(|v| (f64::from(v) - f64::from(decoded(v))).abs()).fold(0.0, f64::max);
    if max_error > 0.0 {
        let distinct = |values: &mut Vec<u32>| {
            values.sort_unstable();
            values.dedup();
            values.len()
        };
        let before = distinct(&mut finite().map(f32::to_bits).collect());
        let after = distinct(&mut finite().map(|v| decoded(v).to_bits()).collect());
        let hi = finite().fold(f32::NEG_INFINITY, f32::max);
        notes.push(format!(
            "intensities are not kept exactly: their range {lo}..{hi} is coded in 65535 steps of {step:.3e}, so \
             {before} distinct values become {after}, each within {max_error:.2e} (an outlier widens the range)"
        ));
    }
    notes
}
