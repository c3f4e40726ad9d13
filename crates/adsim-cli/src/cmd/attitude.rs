//! `adsim attitude`: QUEST per aligned epoch of a run, uncalibrated and calibrated side by side,
//! with σ; with truth in the run, the error statistics of both.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use adsim_io::calfile::CalFile;
use adsim_io::offline::{
    Evaluation, RunSamples, SolutionScore, euler_errors_deg, evaluate, load_run, replay,
};
use adsim_io::pipeline::{AttitudeOutput, EpochSolver, PipelineConfig, flag_names};
use adsim_io::run::{AttitudeKind, RunMessage, RunReader, RunWriter};
use anyhow::{Context, bail};

use crate::runargs::ProcessArgs;

/// Arguments of `adsim attitude`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file (.mcap).
    pub run: PathBuf,
    /// Calibration (cal.json) for the calibrated solution.
    #[arg(long)]
    pub cal: Option<PathBuf>,
    /// Write the attitude history: `.csv` (one row per epoch) or `.mcap` (the run plus
    /// `/attitude/…` and `/tf`).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Reference, weights and noise.
    #[command(flatten)]
    pub process: ProcessArgs,
}

/// What `attitude` computed.
pub struct AttitudeReport {
    /// The run.
    pub run: RunSamples,
    /// Every epoch's output.
    pub outputs: Vec<AttitudeOutput>,
    /// Aligner counts.
    pub align: adsim_io::align::AlignStats,
    /// Scores against the truth.
    pub evaluation: Option<Evaluation>,
    /// What limits the calibrated attitude.
    pub limitations: Vec<String>,
}

/// Loads, replays and scores a run.
pub fn compute(
    run_path: &Path,
    cal: Option<CalFile>,
    process: &ProcessArgs,
) -> anyhow::Result<AttitudeReport> {
    eprintln!("reading {}", run_path.display());
    let run = load_run(run_path).with_context(|| format!("reading run {}", run_path.display()))?;
    if let Some(t) = &run.truncated {
        eprintln!("warning: {t}; using the messages before the cut");
    }
    if run.counts[0] == 0 || run.counts[1] == 0 {
        bail!(
            "{}: no decoded {} samples: nothing to align",
            run_path.display(),
            if run.counts[0] == 0 {
                "magnetometer (/mag)"
            } else {
                "IMU (/imu)"
            }
        );
    }
    let config = PipelineConfig {
        calibration: cal,
        ..process.pipeline()
    };
    let solver = EpochSolver::new(&config).context("pipeline configuration")?;
    let limitations = solver.limitations(config.calibration.as_ref());
    eprintln!(
        "aligning and solving {} mag / {} imu / {} gps samples",
        run.counts[0], run.counts[1], run.counts[2]
    );
    let (outputs, align) = replay(&run, config).context("attitude pipeline")?;
    if outputs.is_empty() {
        if align.dropped_no_reference > 0 {
            bail!(
                "{}: no usable GPS fix (PDOP < {}) in the run and no --site: the reference field is unknown; give --site LAT,LON,HEIGHT",
                run_path.display(),
                process.pdop_limit
            );
        }
        bail!(
            "{}: no epoch could be aligned ({align:?})",
            run_path.display()
        );
    }
    let evaluation = evaluate(&outputs, &run.truth_attitude);
    Ok(AttitudeReport {
        run,
        outputs,
        align,
        evaluation,
        limitations,
    })
}

/// Prints the summary tables to stdout.
pub fn print_report(r: &AttitudeReport, out: &mut dyn Write) -> std::io::Result<()> {
    let a = &r.align;
    writeln!(
        out,
        "epochs        {} (IMU rate; {} without a usable fix)",
        a.epochs, a.epochs_without_usable_fix
    )?;
    let site = r
        .outputs
        .iter()
        .filter(|o| o.epoch.flags.site_reference)
        .count();
    if site > 0 {
        writeln!(
            out,
            "reference     configured site (--site) for {site} epochs: no usable GPS fix"
        )?;
    }
    if r.run.reconstructed_time() {
        writeln!(
            out,
            "time          reconstructed from nominal rates (imported bare captures)"
        )?;
    }
    let dropped = a.dropped_before_first_mag
        + a.dropped_mag_gap
        + a.dropped_no_reference
        + a.dropped_overflow;
    if dropped > 0 {
        writeln!(
            out,
            "dropped       {dropped} IMU samples (before first mag {}, mag gap {}, no reference {}, overflow {})",
            a.dropped_before_first_mag,
            a.dropped_mag_gap,
            a.dropped_no_reference,
            a.dropped_overflow
        )?;
    }
    // Mean and σ of the solutions.
    let mean = |pick: &dyn Fn(&AttitudeOutput) -> Option<[f64; 6]>| {
        let v: Vec<[f64; 6]> = r.outputs.iter().filter_map(pick).collect();
        let n = v.len().max(1) as f64;
        let mut m = [0.0; 6];
        for x in &v {
            for i in 0..6 {
                m[i] += x[i] / n;
            }
        }
        (m, v.len())
    };
    let row = |e: &adsim_io::pipeline::AttitudeEstimate| {
        let d = e.euler_deg();
        let s = e.euler_std_rad.map(f64::to_degrees);
        [d[0], d[1], d[2], s[0], s[1], s[2]]
    };
    let (mu, nu) = mean(&|o| o.uncalibrated.as_ref().ok().map(row));
    // With a truth, the NEES beside each σ says which σ is honest (3 when it is).
    let nees = |calibrated: bool| {
        r.evaluation
            .as_ref()
            .and_then(|ev| {
                if calibrated {
                    ev.calibrated.as_ref()
                } else {
                    Some(&ev.uncalibrated)
                }
            })
            .map_or(String::new(), |s| format!("  NEES {:7.2}", s.nees_mean))
    };
    writeln!(out)?;
    writeln!(
        out,
        "mean sigma (deg)       roll    pitch  heading{}",
        if r.evaluation.is_some() {
            "   (NEES: 3 if the sigma is honest)"
        } else {
            ""
        }
    )?;
    writeln!(
        out,
        "  uncalibrated      {:7.3}  {:7.3}  {:7.3}{}   ({nu} epochs)",
        mu[3],
        mu[4],
        mu[5],
        nees(false)
    )?;
    if r.outputs.iter().any(|o| o.calibrated.is_some()) {
        let (mc, nc) = mean(&|o| o.calibrated.as_ref().and_then(|c| c.as_ref().ok()).map(row));
        writeln!(
            out,
            "  calibrated        {:7.3}  {:7.3}  {:7.3}{}   ({nc} epochs)",
            mc[3],
            mc[4],
            mc[5],
            nees(true)
        )?;
    }
    if let Some(ev) = &r.evaluation {
        writeln!(out)?;
        writeln!(out, "error against truth (estimate - truth, deg)")?;
        writeln!(
            out,
            "                  angle      rms      min      max   mean σ  |e|<=3σ"
        )?;
        let mut table = |name: &str, s: &SolutionScore| -> std::io::Result<()> {
            for (i, angle) in ["roll", "pitch", "heading"].iter().enumerate() {
                let a = &s.angles[i];
                writeln!(
                    out,
                    "  {:<14} {:<7} {:8.3} {:8.3} {:8.3} {:8.3} {:7.1}%",
                    if i == 0 { name } else { "" },
                    angle,
                    a.rms_deg,
                    a.min_deg,
                    a.max_deg,
                    a.mean_std_deg,
                    100.0 * a.within_3sigma
                )?;
            }
            writeln!(
                out,
                "  {:<14} NEES mean {:.2} (3 if σ is honest), {:.1}% below the χ²₃ 99% point, {} epochs",
                "",
                s.nees_mean,
                100.0 * s.nees_within_99,
                s.epochs
            )
        };
        table("uncalibrated", &ev.uncalibrated)?;
        if let Some(c) = &ev.calibrated {
            table("calibrated", c)?;
            let ratio = ev.uncalibrated.angles[2].rms_deg / c.angles[2].rms_deg.max(1e-12);
            writeln!(out, "  heading rms: calibrated is {ratio:.1}x smaller")?;
        }
    }
    for l in &r.limitations {
        writeln!(out, "note: {l}")?;
    }
    Ok(())
}

fn write_csv(r: &AttitudeReport, path: &Path) -> anyhow::Result<()> {
    let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = BufWriter::new(f);
    let truth = !r.run.truth_attitude.is_empty();
    write!(
        w,
        "t_ns,flags,roll_deg,pitch_deg,heading_deg,roll_std_deg,pitch_std_deg,heading_std_deg,cal_roll_deg,cal_pitch_deg,cal_heading_deg,cal_roll_std_deg,cal_pitch_std_deg,cal_heading_std_deg"
    )?;
    if truth {
        write!(
            w,
            ",true_roll_deg,true_pitch_deg,true_heading_deg,err_roll_deg,err_pitch_deg,err_heading_deg,cal_err_roll_deg,cal_err_pitch_deg,cal_err_heading_deg"
        )?;
    }
    writeln!(w)?;
    let cells = |e: Option<&adsim_io::pipeline::AttitudeEstimate>| -> String {
        match e {
            Some(e) => {
                let d = e.euler_deg();
                let s = e.euler_std_rad.map(f64::to_degrees);
                format!(
                    "{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}",
                    d[0], d[1], d[2], s[0], s[1], s[2]
                )
            }
            None => ",,,,,".into(),
        }
    };
    for o in &r.outputs {
        let u = o.uncalibrated.as_ref().ok();
        let c = o.calibrated.as_ref().and_then(|c| c.as_ref().ok());
        write!(
            w,
            "{},{},{},{}",
            o.epoch.t_ns,
            flag_names(&o.epoch.flags).join("|"),
            cells(u),
            cells(c)
        )?;
        if truth {
            match r.run.truth_attitude.get(&o.epoch.t_ns) {
                Some(q) => {
                    let t = adsim_core::attitude::euler_from_quaternion(q);
                    let h = t.heading_rad.to_degrees().rem_euclid(360.0);
                    write!(
                        w,
                        ",{:.5},{:.5},{:.5}",
                        t.roll_rad.to_degrees(),
                        t.pitch_rad.to_degrees(),
                        h
                    )?;
                    for e in [u, c] {
                        match e {
                            Some(e) => {
                                let d = euler_errors_deg(e, q);
                                write!(w, ",{:.5},{:.5},{:.5}", d[0], d[1], d[2])?;
                            }
                            None => write!(w, ",,,")?,
                        }
                    }
                }
                None => write!(w, ",,,,,,,,,")?,
            }
        }
        writeln!(w)?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn write_mcap(r: &AttitudeReport, input: &Path, path: &Path) -> anyhow::Result<()> {
    if input.canonicalize().ok() == path.canonicalize().ok() {
        bail!("{}: the output must not be the input run", path.display());
    }
    let mut w = RunWriter::create(path).with_context(|| format!("creating {}", path.display()))?;
    // What cannot be read from the input is said, not silently left out of the copy.
    let warn = |what: &str, e: &dyn std::fmt::Display| {
        eprintln!(
            "adsim attitude: {}: {what} not copied to {}: {e}",
            input.display(),
            path.display()
        );
    };
    match RunReader::metadata(input) {
        Ok(metadata) => {
            for m in metadata {
                w.put_metadata(&m.name, &m.entries)?;
            }
        }
        Err(e) => warn("metadata", &e),
    }
    match RunReader::attachments(input) {
        Ok(attachments) => {
            for a in attachments {
                match a.json() {
                    Ok(v) => w.attach_json(&a.name, a.log_time_ns, &v)?,
                    Err(e) => warn(&format!("attachment {}", a.name), &e),
                }
            }
        }
        Err(e) => warn("attachments", &e),
    }
    let mut outputs = r.outputs.iter().peekable();
    let write_until = |w: &mut RunWriter,
                       t: i64,
                       outputs: &mut std::iter::Peekable<std::slice::Iter<'_, AttitudeOutput>>|
     -> anyhow::Result<()> {
        while let Some(o) = outputs.next_if(|o| o.epoch.t_ns <= t) {
            if let Ok(e) = &o.uncalibrated {
                w.write_attitude(
                    AttitudeKind::Uncalibrated,
                    o.epoch.t_ns,
                    &e.to_message(&o.epoch.flags),
                )?;
            }
            if let Some(Ok(e)) = &o.calibrated {
                w.write_attitude(
                    AttitudeKind::Calibrated,
                    o.epoch.t_ns,
                    &e.to_message(&o.epoch.flags),
                )?;
            }
        }
        Ok(())
    };
    let mut reader =
        RunReader::open(input).with_context(|| format!("reading {}", input.display()))?;
    let mut unreadable = 0u64;
    let mut first_error = None;
    for m in reader.by_ref() {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                unreadable += 1;
                first_error.get_or_insert_with(|| e.to_string());
                continue;
            }
        };
        write_until(&mut w, m.log_time_ns(), &mut outputs)?;
        match m {
            RunMessage::Raw {
                device,
                log_time_ns,
                bytes,
            } => w.write_raw(device, log_time_ns, &bytes)?,
            RunMessage::Tx {
                device,
                log_time_ns,
                bytes,
            } => w.write_tx(device, log_time_ns, &bytes)?,
            RunMessage::Mag { log_time_ns, msg } => w.write_mag(log_time_ns, &msg)?,
            RunMessage::Imu { log_time_ns, msg } => w.write_imu(log_time_ns, &msg)?,
            RunMessage::Fix {
                log_time_ns,
                publish_time_ns,
                fix,
            } => w.write_fix(log_time_ns, publish_time_ns, &fix)?,
            RunMessage::Log {
                log_time_ns,
                level,
                name,
                message,
            } => w.write_log(log_time_ns, level, &name, &message)?,
            RunMessage::Truth {
                topic_suffix,
                log_time_ns,
                value,
            } => w.write_truth_json(&topic_suffix, log_time_ns, &value)?,
            // Old attitude, /tf and /gps/location are regenerated.
            _ => {}
        }
    }
    if let Some(e) = first_error {
        warn(&format!("{unreadable} unreadable messages"), &e);
    }
    if let Some(why) = reader.truncated() {
        warn("the part after the cut", &why);
    }
    write_until(&mut w, i64::MAX, &mut outputs)?;
    w.finish()
        .with_context(|| format!("finishing {}", path.display()))?;
    Ok(())
}

/// Writes the attitude history to `path` (.csv or .mcap).
pub fn write_output(r: &AttitudeReport, input: &Path, path: &Path) -> anyhow::Result<()> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("csv") => write_csv(r, path),
        Some("mcap") => write_mcap(r, input, path),
        _ => bail!("{}: output must end in .csv or .mcap", path.display()),
    }
}

/// Runs `adsim attitude`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let cal = match &args.cal {
        Some(p) => {
            Some(CalFile::load(p).with_context(|| format!("reading calibration {}", p.display()))?)
        }
        None => None,
    };
    let report = compute(&args.run, cal, &args.process)?;
    if let Some(o) = &args.output {
        write_output(&report, &args.run, o)?;
        eprintln!("wrote {}", o.display());
    }
    let stdout = std::io::stdout();
    print_report(&report, &mut stdout.lock())?;
    Ok(())
}
