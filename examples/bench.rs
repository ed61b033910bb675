//! Speed and memory of `encode` and `decode` on one file: wall time over several runs and the
//! peak heap each needs, counted by a global allocator (so the input cloud and file bytes held by
//! this program are not counted, only what the codec allocates on top).
//!
//! ```sh
//! cargo run --release --example bench -- ../shared/data/kitti/val/driveD_0000000048.bin
//! cargo run --release --example bench -- tile.laz --precision 0.01,0.2 --runs 5 --threads 1
//! ```
//! Options: `--precision P[,P...]` (default 0.01), `--runs N` (default 10), `--threads T` (default 0:
//! all cores), `--merge-duplicates`, `--region XMIN,YMIN,XMAX,YMAX` (also time decoding that box,
//! spec §6.1).
use pct::codec::{decode, encode, DecodeOptions, EncodeOptions};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// The system allocator, counting the bytes live now and the most live since the last reset.
struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded unchanged to the system allocator.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(live, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        // SAFETY: `p` came from `alloc` with this layout.
        unsafe { System.dealloc(p, layout) }
    }
    unsafe fn realloc(&self, p: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: forwarded unchanged to the system allocator.
        let q = unsafe { System.realloc(p, layout, new_size) };
        if !q.is_null() {
            if new_size >= layout.size() {
                let live = LIVE.fetch_add(new_size - layout.size(), Ordering::Relaxed) + new_size - layout.size();
                PEAK.fetch_max(live, Ordering::Relaxed);
            } else {
                LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
            }
        }
        q
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Runs `f` `runs` times: (median ms, min ms, peak heap bytes above what was live before, result).
fn measure<R>(runs: usize, mut f: impl FnMut() -> R) -> (f64, f64, usize, R) {
    let mut times = Vec::with_capacity(runs);
    let mut peak = 0;
    let mut last = None;
    for _ in 0..runs.max(1) {
        drop(last.take());
        let before = LIVE.load(Ordering::Relaxed);
        PEAK.store(before, Ordering::Relaxed);
        let t = Instant::now();
        let r = f();
        times.push(t.elapsed().as_secs_f64() * 1e3);
        peak = peak.max(PEAK.load(Ordering::Relaxed) - before);
        last = Some(r);
    }
    times.sort_by(f64::total_cmp);
    (times[times.len() / 2], times[0], peak, last.expect("at least one run"))
}

fn main() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let (mut input, mut steps, mut runs, mut threads, mut merge) = (None, vec![0.01], 10, 0, false);
    let mut region = None;
    while let Some(a) = args.next() {
        let mut value = |name: &str| args.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--precision" => {
                steps = value("--precision")?
                    .split(',')
                    .map(|s| s.parse().map_err(|e| format!("{s}: {e}")))
                    .collect::<Result<_, _>>()?
            }
            "--runs" => runs = value("--runs")?.parse().map_err(|e| format!("--runs: {e}"))?,
            "--threads" => threads = value("--threads")?.parse().map_err(|e| format!("--threads: {e}"))?,
            "--merge-duplicates" => merge = true,
            "--region" => {
                region = Some(pct::codec::region::Region::parse(&value("--region")?).map_err(|e| e.to_string())?)
            }
            _ if input.is_none() => input = Some(std::path::PathBuf::from(a)),
            other => return Err(format!("unexpected argument {other}")),
        }
    }
    let input = input
        .ok_or("usage: bench FILE [--precision P,..] [--runs N] [--threads T] [--merge-duplicates] [--region R]")?;
    let bytes = std::fs::read(&input).map_err(|e| format!("{}: {e}", input.display()))?;
    let format = pct::formats::Format::detect(&input, &bytes).ok_or("cannot tell the input's format")?;
    let mut cloud = pct::formats::read(&bytes, format, &pct::Budget::new(pct::Limits::default()))
        .map_err(|e| format!("{}: {e}", input.display()))?;
    cloud.drop_non_finite();
    let n = cloud.len();
    println!("{}: {n} points, {runs} runs, threads {threads} (0 = all cores)", input.display());
    println!("| precision (m) | bytes | bits/point | encode ms (median / min) | encode peak heap (MiB) | decode ms (median / min) | decode peak heap (MiB) |");
    println!("|---|---|---|---|---|---|---|");
    let mib = |b: usize| b as f64 / (1 << 20) as f64;
    for step in steps {
        let opts = EncodeOptions { step, threads, merge_duplicates: merge, ..Default::default() };
        let (enc_med, enc_min, enc_peak, file) = measure(runs, || encode(&cloud, &opts));
        let file = file.map_err(|e| e.to_string())?;
        let dopts = DecodeOptions { threads, ..Default::default() };
        let (dec_med, dec_min, dec_peak, decoded) = measure(runs, || decode(&file, &dopts));
        decoded.map_err(|e| e.to_string())?;
        let region_row = match region {
            None => String::new(),
            Some(r) => {
                let ropts = DecodeOptions { region: Some(r), ..dopts.clone() };
                let (med, min, peak, part) = measure(runs, || decode(&file, &ropts));
                let part = part.map_err(|e| e.to_string())?;
                format!(
                    "\n| {step}, region: {} points, {} of {} chunks | | | | | {med:.1} / {min:.1} | {:.1} |",
                    part.cloud.len(),
                    part.chunks_decoded,
                    part.header.chunk_count,
                    mib(peak)
                )
            }
        };
        println!(
            "| {step} | {} | {:.3} | {enc_med:.1} / {enc_min:.1} | {:.1} | {dec_med:.1} / {dec_min:.1} | {:.1} |{region_row}",
            file.len(),
            file.len() as f64 * 8.0 / n.max(1) as f64,
            mib(enc_peak),
            mib(dec_peak)
        );
    }
    Ok(())
}
