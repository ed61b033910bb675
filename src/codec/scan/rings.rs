//! Estimator (temporary).

#[cfg(test)]
mod estimate {
    use super::super::*;
    use crate::entropy::Encoder;

    fn var(name: &str) -> i64 {
        std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(0)
    }

    fn load(path: &std::path::Path) -> Vec<[f64; 3]> {
        let b = std::fs::read(path).unwrap();
        b.chunks_exact(16)
            .map(|r| std::array::from_fn(|a| f32::from_le_bytes(r[a * 4..a * 4 + 4].try_into().unwrap()) as f64))
            .collect()
    }

    const TURN: i64 = 105_414_357; // 2π · 2^24

    fn wrap(d: i64) -> i64 {
        let d = d.rem_euclid(TURN);
        if d > TURN / 2 {
            d - TURN
        } else {
            d
        }
    }

    fn med(a: i64, b: i64, c: i64) -> i64 {
        a.max(b).min(a.min(b).max(c))
    }

    /// Bytes of (steps, range, elevation, azimuth) streams of a chunk, ring-major.
    fn code(points: &[Spherical], step_s: i64) -> [usize; 4] {
        let rp = var("RP");
        let rc = var("RC");
        let ep = var("EP");
        let ap = var("AP");
        let ac = var("AC");
        let sh = var("SH").max(1) as u32;
        let mut enc: [Encoder; 4] = std::array::from_fn(|_| Encoder::new());
        let mut ms = vec![IntModel::default(); 16 * 4 * 64];
        let mut run = 0usize;
        let sc = var("SC");
        let step_s = if ap >= 2 { step_s / ap } else { step_s };
        let mut mr = vec![IntModel::default(); 13 * 16 * 4];
        let mut me = vec![IntModel::default(); 13 * 16];
        let mut ma = vec![IntModel::default(); 13 * 16];
        let n = points.len();
        let mut up_of = vec![usize::MAX; n];
        let mut dr_of = vec![0i64; n];
        let mut n_of = vec![0i64; n];
        let mut errs = vec![[0i64; 3]; n];
        let (mut ps, mut cs) = (usize::MAX, 0usize);
        let mut u = usize::MAX;
        let mut prev_n = 1i64;
        let mut cl = [0usize; 3];
        const F: u32 = 8;
        let (mut afil, mut sfil, mut efil) = (0i64, step_s << F, 0i64);
        for j in 1..n {
            let p = points[j];
            let l = points[j - 1];
            let (le, la) = fine(&l);
            let (pe_f, pa_f) = fine(&p);
            let k = angle_bits(p.range);
            // shot steps
            let nn = if step_s == 0 { 1 } else { ((pa_f - la) as f64 / step_s as f64).round() as i64 };
            let new_ring = (nn * step_s).abs() >= 1 << 24;
            let pn = match prev_n {
                0..=2 => prev_n as usize,
                _ => 3,
            };
            let upn = if ps != usize::MAX {
                let mut v = u;
                while v + 1 < cs
                    && wrap(fine(&points[v + 1]).1 - (la + 2 * step_s)).abs()
                        <= wrap(fine(&points[v]).1 - (la + 2 * step_s)).abs()
                {
                    v += 1;
                }
                (n_of[v].clamp(0, 3) as usize) * 4 + n_of[v.saturating_sub(1)].clamp(0, 3) as usize
            } else {
                0
            };
            let sctx = match sc {
                3 => run.min(15) * 64 + pn * 16 + upn,
                4 => pn * 16 + upn,
                0 => pn,
                1 => run.min(15) * 4 + pn,
                _ => (run.min(15) * 4 + pn) * 16 + class(cl[2] as i64).min(15),
            };
            if ap != 0 {
                enc[0].int_(&mut ms[sctx], nn - ap.max(1));
            }
            run = if nn == prev_n { run + 1 } else { 0 };
            prev_n = nn;
            n_of[j] = nn;
            if new_ring {
                ps = cs;
                cs = j;
                u = ps;
                afil = pa_f << F;
                sfil = step_s << F;
            }
            let pa_pred = if ap == 0 {
                la + step_s
            } else if new_ring || ap >= 2 {
                la + nn * step_s
            } else {
                (afil >> F) + nn * (sfil >> F)
            };
            // up cursor
            if ps != usize::MAX {
                while u + 1 < cs
                    && wrap(fine(&points[u + 1]).1 - pa_pred).abs() <= wrap(fine(&points[u]).1 - pa_pred).abs()
                {
                    u += 1;
                }
                up_of[j] = u;
            }
            let lr = l.range;
            let (upr, ulr, has_up) = if up_of[j] != usize::MAX && up_of[j - 1] != usize::MAX {
                (points[up_of[j]].range, points[up_of[j - 1]].range, true)
            } else {
                (lr, lr, false)
            };
            let cands = [lr, upr, lr + upr - ulr, med(lr, upr, lr + upr - ulr)];
            let pr = match rp {
                0 => lr,
                1 => upr,
                2 => cands[2],
                3 => cands[3],
                4 | 5 => {
                    // best at left (and up)
                    let mut best = 0;
                    let mut be = i64::MAX;
                    for c in 0..4 {
                        let mut e = errs[j - 1][c.min(2)].abs();
                        if rp == 5 && has_up {
                            e += errs[up_of[j]][c.min(2)].abs();
                        }
                        if c < 3 && e < be {
                            be = e;
                            best = c;
                        }
                    }
                    if has_up {
                        cands[best]
                    } else {
                        lr
                    }
                }
                _ => unreachable!(),
            };
            for c in 0..3 {
                errs[j][c] = p.range - cands[c];
            }
            let dr = p.range - pr;
            let upcls = if has_up { class(dr_of[up_of[j]]) } else { cl[0] };
            let gcls = if has_up { class((lr - upr) >> sh).min(15) } else { 0 };
            let gap = usize::from(if ap >= 2 { !(1..=2).contains(&nn) } else { nn != 1 });
            let rctx = match rc {
                0 => cl[0],
                1 => cl[0] * 2 + gap,
                2 => {
                    class((dr_of[j - 1].abs() + if has_up { dr_of[up_of[j]].abs() } else { dr_of[j - 1].abs() }) / 2)
                        * 2
                        + gap
                }
                3 => cl[0] * 16 + upcls,
                4 => (cl[0] * 16 + gcls) * 2 + gap,
                5 => {
                    (class((dr_of[j - 1].abs() + if has_up { dr_of[up_of[j]].abs() } else { dr_of[j - 1].abs() }) / 2)
                        * 16
                        + gcls)
                        * 2
                        + gap
                }
                6 => class((dr_of[j - 1].abs() + dr_of[j.saturating_sub(2)].abs()) / 2),
                7 => class(
                    (dr_of[j - 1].abs() * 2 + dr_of[j.saturating_sub(2)].abs() + dr_of[j.saturating_sub(3)].abs()) / 4,
                ),
                8 => class(dr_of[j - 1].abs() + dr_of[j.saturating_sub(2)].abs()),
                _ => unreachable!(),
            };
            enc[1].int_(&mut mr[rctx], dr);
            dr_of[j] = dr;
            // elevation
            let pe_pred = match ep {
                0 => le,
                1 => {
                    if j == 1 || new_ring {
                        le
                    } else {
                        efil >> F
                    }
                }
                2 => {
                    if j == 1 || new_ring || class(dr) > 6 {
                        le
                    } else {
                        efil >> F
                    }
                }
                _ => unreachable!(),
            };
            let de = p.elevation - to_grid(pe_pred, k);
            enc[2].int_(&mut me[cl[1]], de);
            let af = var("AF").max(1) as u32;
            let ef = var("EF").max(1) as u32;
            if j == 1 || new_ring || (ep == 2 && class(dr) > 6) {
                efil = pe_f << F;
            } else {
                efil += ((pe_f << F) - efil) >> ef;
            }
            let da = p.azimuth - to_grid(pa_pred, k);
            let actx = match ac {
                0 => cl[2],
                1 => cl[2] * 2 + gap,
                _ => unreachable!(),
            };
            enc[3].int_(&mut ma[actx], da);
            if ap == 1 && !new_ring {
                let pred = afil + nn * sfil;
                let err = (pa_f << F) - pred;
                afil = pred + (err >> af);
                if nn == 1 {
                    sfil += err >> var("BF").max(1);
                }
            }
            cl = [class(dr), class(de), class(da)];
        }
        enc.map(|e| e.finish().len())
    }

    trait IntCode {
        fn int_(&mut self, m: &mut IntModel, v: i64);
    }
    impl IntCode for Encoder {
        fn int_(&mut self, m: &mut IntModel, v: i64) {
            self.int(m, v);
        }
    }

    #[test]
    #[ignore]
    fn estimate() {
        let step: f64 = std::env::var("STEP").ok().and_then(|v| v.parse().ok()).unwrap_or(0.001);
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kitti/val");
        let filter = std::env::var("FILES").unwrap_or("driveD".into());
        let mut files: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.to_string_lossy().contains(&filter))
            .collect();
        files.sort();
        let mut total = [0usize; 4];
        let mut base = 0usize;
        let mut real = 0usize;
        let mut count = 0;
        for f in &files {
            let pos = load(f);
            let lo = std::array::from_fn(|a| pos.iter().map(|p| p[a]).fold(f64::INFINITY, f64::min));
            let hi = std::array::from_fn(|a| pos.iter().map(|p| p[a]).fold(f64::NEG_INFINITY, f64::max));
            let centre = CentreSearch::new(&pos, (lo, hi), step).refine();
            let cells = grid_cells(&pos, step);
            let cc = centre_cell(centre, step).unwrap();
            let points: Vec<Spherical> = match &cells {
                Some(c) => c
                    .iter()
                    .map(|k| quantise(std::array::from_fn(|a| (k[a] - cc[a]) as f64 * step), step).unwrap())
                    .collect(),
                None => {
                    pos.iter().map(|p| quantise(std::array::from_fn(|a| p[a] - centre[a]), step).unwrap()).collect()
                }
            };
            for (ci, ch) in points.chunks(32768).enumerate() {
                let lag = lag::choose_lag(ch);
                let median = input_steps(&pos[ci * 32768..], centre, lag);
                let s = lag::azimuth_step(ch, 1);
                let b = code(ch, s);
                (0..4).for_each(|i| total[i] += b[i]);
                base += encode_chunk_as(centre, Source::Points(ch, None, None), Frame::Layouts, None).len();
                real += encode_chunk_shots(centre, Source::Points(ch, None, None), Some((lag, &median))).len();
                let p = ShotParams::choose(ch, Some((lag, &median)));
                if count == 0 {
                    println!("{p:?} own {:?}", ShotParams::choose(ch, None));
                }
            }
            count += points.len();
        }
        let bpp = |b: usize| b as f64 * 8.0 / count as f64;
        println!(
            "steps {:.4} range {:.4} elev {:.4} azim {:.4} sum {:.4} | lag chunk (no cells) {:.4} shots {:.4}",
            bpp(total[0]),
            bpp(total[1]),
            bpp(total[2]),
            bpp(total[3]),
            bpp(total.iter().sum()),
            bpp(base),
            bpp(real)
        );
    }
}
