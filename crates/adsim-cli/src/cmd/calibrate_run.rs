//! `adsim calibrate RUN.mcap`: the calibrate command on a recorded run — magnetometer against
//! IGRF along the path (per-sample magnitude at the latest usable fix), accelerometer against
//! WGS-84 gravity on static intervals — with the paper-style tables and, for simulated runs,
//! each parameter's error against the truth in σ.

use std::io::Write;
use std::path::Path;

use adsim_io::offline::{RunCalOptions, RunCalibration, SensorResult, calibrate_run_file};
use adsim_io::runcal::ParameterVsTruth;
use adsim_io::sim::truth::{MPS2_PER_G, NT_PER_MG};
use anyhow::{Context, bail};

use crate::runargs::ProcessArgs;

/// The library's run-calibration options with the process arguments applied.
pub fn options(process: &ProcessArgs) -> RunCalOptions {
    RunCalOptions {
        align: process.align(),
        mag_noise_nt: process.mag_noise_nt,
        accel_noise_mps2: process.accel_noise_mps2,
        ..RunCalOptions::default()
    }
    .with_mag_reference_sigma(&process.reference_sigma())
}

/// Calibrates both sensors of a run (progress on stderr).
pub fn calibrate_run(path: &Path, process: &ProcessArgs) -> anyhow::Result<RunCalibration> {
    calibrate_run_with(path, &options(process))
}

/// [`calibrate_run`] with explicit options.
pub fn calibrate_run_with(path: &Path, opts: &RunCalOptions) -> anyhow::Result<RunCalibration> {
    eprintln!("reading {}", path.display());
    let r = calibrate_run_file(path, opts).with_context(|| path.display().to_string())?;
    if let Some(t) = &r.truncated {
        eprintln!("warning: run truncated: {t}; calibrated with the messages before the cut");
    }
    for (name, s) in [("magnetometer", &r.mag), ("accelerometer", &r.accel)] {
        if let Ok(s) = s {
            eprintln!("calibrated the {name} on {} samples", s.data.samples.len());
        }
    }
    Ok(r)
}

fn table(
    out: &mut dyn Write,
    title: &str,
    r: &SensorResult,
    unit: &str,
    paper_unit: &str,
    per_paper_unit: f64,
    truth: Option<&[ParameterVsTruth; 9]>,
) -> std::io::Result<()> {
    let c = &r.calibration;
    writeln!(
        out,
        "{title}: model {}, {} samples ({} outliers), residual {:.3} -> {:.3} {unit} (rms)",
        c.model,
        c.samples,
        c.outliers,
        (c.residual_before.mean.powi(2) + c.residual_before.std.powi(2)).sqrt(),
        (c.residual_after.mean.powi(2) + c.residual_after.std.powi(2)).sqrt(),
    )?;
    if r.data.intervals > 0 {
        writeln!(out, "  static intervals: {}", r.data.intervals)?;
    }
    if r.data.from_site > 0 {
        writeln!(
            out,
            "  reference: configured site (--site) for {} samples (no usable GPS fix)",
            r.data.from_site
        )?;
    }
    if r.data.without_current_fix > 0 {
        writeln!(
            out,
            "  reference: last usable fix for {} samples taken while PDOP >= limit",
            r.data.without_current_fix
        )?;
    }
    let truth = truth.map(|t| core::array::from_fn(|i| (t[i].truth, t[i].err_sigma)));
    write!(
        out,
        "{}",
        super::calibrate::parameter_table(
            c,
            unit,
            Some((paper_unit, per_paper_unit)),
            truth.as_ref()
        )
    )?;
    for n in &r.notes {
        writeln!(out, "  note: {n}")?;
    }
    let held: Vec<String> = c
        .observability
        .unobservable()
        .map(|u| u.to_string())
        .collect();
    if !held.is_empty() {
        writeln!(out, "  not observable from this run: {}", held.join("; "))?;
    }
    Ok(())
}

/// Prints the paper-style tables.
pub fn print(r: &RunCalibration, out: &mut dyn Write) -> std::io::Result<()> {
    if let Some(t) = &r.truncated {
        writeln!(out, "run truncated: {t}")?;
    }
    writeln!(
        out,
        "samples: mag {} | imu {} | gps {}",
        r.counts[0], r.counts[1], r.counts[2]
    )?;
    match &r.mag {
        Ok(m) => table(
            out,
            "Magnetometer (Table 1)",
            m,
            "nT",
            "mG",
            NT_PER_MG,
            r.truth_comparison
                .as_ref()
                .and_then(|t| t.magnetometer.as_ref()),
        )?,
        Err(e) => writeln!(out, "Magnetometer: not calibrated: {e}")?,
    }
    writeln!(out)?;
    match &r.accel {
        Ok(a) => table(
            out,
            "Accelerometer (Table 2)",
            a,
            "m/s2",
            "g",
            MPS2_PER_G,
            r.truth_comparison
                .as_ref()
                .and_then(|t| t.accelerometer.as_ref()),
        )?,
        Err(e) => writeln!(out, "Accelerometer: not calibrated: {e}")?,
    }
    if r.truth_comparison.is_some() {
        writeln!(
            out,
            "(err/sigma: estimate minus the simulation's truth, in the reported sigma)"
        )?;
    }
    print_self_check(r, out)
}

/// The self-check lines.
pub fn print_self_check(r: &RunCalibration, out: &mut dyn Write) -> std::io::Result<()> {
    let c = &r.self_check;
    writeln!(out)?;
    writeln!(out, "Self-check (the run's own data, no truth):")?;
    if let (Some(b), Some(a)) = (c.mag_residual_rms_before, c.mag_residual_rms_after) {
        writeln!(out, "  magnetometer |h| - |IGRF| rms: {b:.3} -> {a:.3} nT")?;
    }
    if let (Some(b), Some(a)) = (c.accel_residual_rms_before, c.accel_residual_rms_after) {
        writeln!(
            out,
            "  accelerometer |f| - g rms (static): {b:.4} -> {a:.4} m/s2"
        )?;
    }
    match (c.dip_std_deg_before, c.dip_std_deg_after) {
        (Some(b), Some(a)) => writeln!(
            out,
            "  magnetometer-gravity angle std over {} quasi-static epochs: {b:.3} -> {a:.3} deg",
            c.dip_epochs
        )?,
        _ => writeln!(
            out,
            "  magnetometer-gravity angle: too few quasi-static epochs ({})",
            c.dip_epochs
        )?,
    }
    if let Some([b, a, r]) = c.dip_mean_deg {
        match c.dip_mean_sigma_deg {
            Some(s) => writeln!(
                out,
                "  magnetometer-gravity angle mean: {b:.3} -> {a:.3} deg (IGRF {r:.3}; the calibration's sigma of it {s:.3})"
            )?,
            None => writeln!(
                out,
                "  magnetometer-gravity angle mean: {b:.3} -> {a:.3} deg (IGRF {r:.3})"
            )?,
        }
    }
    for (name, d) in ["magnetometer", "accelerometer"]
        .iter()
        .zip(c.block_disagreement_sigmas)
    {
        if let Some(d) = d {
            writeln!(
                out,
                "  {name}: time blocks agree within {d:.2} sigma (limit 4)"
            )?;
        }
    }
    if c.passed() {
        writeln!(out, "  result: the calibration improves every check")?;
    } else {
        for p in &c.problems {
            writeln!(out, "  problem: {p}")?;
        }
    }
    Ok(())
}

fn model_choice(m: super::calibrate::ModelArg) -> adsim_core::calib::ModelChoice {
    use super::calibrate::ModelArg;
    use adsim_core::calib::{Model, ModelChoice};
    match m {
        ModelArg::Auto => ModelChoice::Auto,
        ModelArg::Full => ModelChoice::Fixed(Model::Full),
        ModelArg::Scale => ModelChoice::Fixed(Model::Scale),
        ModelArg::Bias => ModelChoice::Fixed(Model::Bias),
        ModelArg::Planar => ModelChoice::Fixed(Model::Planar),
        ModelArg::Horizontal => ModelChoice::Fixed(Model::Horizontal),
    }
}

fn positive(name: &str, v: Option<f64>) -> anyhow::Result<Option<f64>> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0) => bail!("{name} must be a σ > 0, got {x}"),
        v => Ok(v),
    }
}

/// `adsim calibrate RUN.mcap [-o cal.json]`: the branch the calibrate command takes for runs.
/// Of the calibrate options it uses `--site` (or `--lat/--lon/--height`), `--sigma` (the
/// magnetometer's noise, nT), `--reference-sigma` (field minus IGRF, nT),
/// `--reference-magnitude` (the local field in nT, indoors, instead of |IGRF|), the models and
/// priors, `--force`, `--format` and `-o`.
pub fn run_from_args(args: &super::calibrate::Args) -> anyhow::Result<()> {
    let site = match (args.site, args.lat, args.lon, args.height) {
        (Some(s), ..) => Some(s),
        (None, Some(lat), Some(lon), Some(h)) => Some(
            crate::runargs::parse_site(&format!("{lat},{lon},{h}")).map_err(anyhow::Error::msg)?,
        ),
        (None, None, None, None) => None,
        _ => bail!("give the site as --site LAT,LON,HEIGHT (or all of --lat, --lon, --height)"),
    };
    let mut process = ProcessArgs {
        site,
        ..ProcessArgs::default()
    };
    if let Some(s) = args.sigma {
        if !(s.is_finite() && s > 0.0) {
            bail!("--sigma must be a noise σ > 0 nT, got {s}");
        }
        process.mag_noise_nt = s;
    }
    if let Some(r) = &args.reference_sigma {
        // a σ given for a run is isotropic, as `--reference-sigma-nt` is for the attitude
        process.reference_sigma_nt = Some(
            r.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .with_context(|| {
                    format!("--reference-sigma `{r}`: for a run give the field-minus-IGRF σ in nT")
                })?,
        );
    }
    let mut opts = options(&process);
    if let Some(h) = args.reference_magnitude {
        if !(h.is_finite() && h > 0.0) {
            bail!("--reference-magnitude must be a field magnitude > 0 nT, got {h}");
        }
        opts.reference_magnitude_nt = Some(h);
    }
    opts.mag_model = model_choice(args.model);
    opts.accel_model = model_choice(args.accel_model);
    if let Some(v) = positive("--mag-bias-prior", args.mag_bias_prior)? {
        opts.mag_prior.bias_std = v;
    }
    if let Some(v) = positive("--mag-scale-prior", args.mag_scale_prior)? {
        opts.mag_prior.scale_std = v;
    }
    if let Some(v) = positive("--mag-misalignment-prior", args.mag_misalignment_prior)? {
        opts.mag_prior.misalignment_std_rad = v;
    }
    if let Some(v) = positive("--accel-bias-prior", args.accel_bias_prior)? {
        opts.accel_bias_prior_mps2 = v;
    }
    if let Some(v) = positive("--accel-scale-prior", args.accel_scale_prior)? {
        opts.accel_prior.scale_std = v;
    }
    if let Some(v) = positive("--accel-misalignment-prior", args.accel_misalignment_prior)? {
        opts.accel_prior.misalignment_std_rad = v;
    }
    let r = calibrate_run_with(&args.file, &opts)?;
    let passed = r.self_check.passed();
    match args.format {
        super::calibrate::Format::Json => print!("{}", r.file.to_json()),
        super::calibrate::Format::Text => {
            let stdout = std::io::stdout();
            print(&r, &mut stdout.lock())?;
        }
    }
    if !passed && !args.force {
        bail!(
            "the calibration does not clearly improve the run's own data ({}); nothing written (--force writes it anyway)",
            r.self_check.problems.join("; ")
        );
    }
    if !passed {
        eprintln!("warning: self-check failed; writing anyway (--force)");
    }
    if let Some(o) = &args.output {
        r.file
            .save(o)
            .with_context(|| format!("writing {}", o.display()))?;
        eprintln!("wrote {}", o.display());
    }
    Ok(())
}
