//! `adsim report RUN.mcap [--cal cal.json] -o report.html [--figures DIR]`: one self-contained
//! HTML page of a run — the path (the paper's Fig. 4), roll/pitch/heading uncalibrated,
//! calibrated, filtered and true with ±σ (Fig. 5), calibrated − uncalibrated (Fig. 6), Tables 1
//! and 2, the calibration's diagnostics, GPS quality and data health. Everything is computed
//! by the library (`adsim_io::offline`, `runcal`, `pipeline`); this module only arranges it.
//!
//! Layout: `data` takes the numbers from the library, `figures` says what each time-series
//! panel draws, `decimate` reduces series for display (min/max per pixel column), `svg` draws,
//! `html` assembles the page around the embedded data and `page.js` (zoom, hover, save).

mod data;
mod decimate;
mod figures;
mod html;
mod svg;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Instant;

use adsim_io::calfile::CalFile;
use adsim_io::offline::load_run;
use anyhow::{Context, bail};

use crate::runargs::ProcessArgs;

/// Arguments of `adsim report`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file (.mcap).
    pub run: PathBuf,
    /// Calibration (cal.json); without it the run is calibrated as `adsim calibrate RUN` does.
    #[arg(long)]
    pub cal: Option<PathBuf>,
    /// The HTML file to write (self-contained: opens offline).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Also write every figure as an SVG file into this directory.
    #[arg(long)]
    pub figures: Option<PathBuf>,
    /// Reference, weights and noise.
    #[command(flatten)]
    pub process: ProcessArgs,
}

/// Rows of series embedded in the page per group at most (2 per column): hours of epochs are
/// reduced by min/max per column, so every extreme stays in the data the page draws from.
const EMBED_COLUMNS: usize = 20_000;

/// Runs `adsim report`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let started = Instant::now();
    // `adsim --quiet` (global) or stderr not a terminal: nothing.
    let progress = crate::progress::enabled();
    let say = |m: &str| {
        if progress {
            eprintln!("{m}");
        }
    };
    let cal = match &args.cal {
        Some(p) => Some((
            p.clone(),
            CalFile::load(p).with_context(|| format!("reading calibration {}", p.display()))?,
        )),
        None => None,
    };
    say(&format!("reading {}", args.run.display()));
    let run = load_run(&args.run).with_context(|| format!("reading run {}", args.run.display()))?;
    if let Some(t) = &run.truncated {
        eprintln!("warning: {t}; using the messages before the cut");
    }
    if run.counts[0] == 0 || run.counts[1] == 0 {
        bail!(
            "{}: no decoded {} samples: nothing to align",
            args.run.display(),
            if run.counts[0] == 0 {
                "magnetometer (/mag)"
            } else {
                "IMU (/imu)"
            }
        );
    }
    let source = match cal {
        Some((p, f)) => data::CalSource::File(p, Box::new(f)),
        None => {
            say("calibrating the run");
            data::CalSource::Run(Box::new(crate::cmd::calibrate_run::options(&args.process)))
        }
    };
    say("solving and drawing");
    let d = data::extract(&args.run, &run, source, args.process.pipeline())?;
    if d.epochs == 0 {
        bail!(
            "{}: no epoch could be aligned (no usable GPS fix and no --site, or no overlapping magnetometer and IMU data)",
            args.run.display()
        );
    }
    let time_figs = figures::time_figures(&d);
    let mut embedded = BTreeMap::new();
    let mut full_rows = BTreeMap::new();
    for (name, g) in figures::groups(&d) {
        full_rows.insert(name.clone(), g.t_s.len());
        let keys: Vec<&String> = g.series.keys().collect();
        let cols: Vec<&[f64]> = g.series.values().map(Vec::as_slice).collect();
        let (t, v) = decimate::min_max_columns(&g.t_s, &cols, EMBED_COLUMNS);
        embedded.insert(
            name,
            data::Group {
                t_s: t,
                series: keys.into_iter().cloned().zip(v).collect(),
            },
        );
    }
    let mut time_svgs = BTreeMap::new();
    for f in &time_figs {
        time_svgs.insert(
            f.id.clone(),
            (svg::time_figure(f, &embedded), caption(&f.id).to_string()),
        );
    }
    let mut static_svgs = vec![(
        "fig-path".to_string(),
        svg::path_figure(&d.path, d.path_heading_source, d.pdop_limit),
        caption("fig-path").to_string(),
    )];
    for sc in &d.scatter {
        static_svgs.push((
            format!("fig-scatter-{}", sc.sensor),
            svg::scatter_figure(sc),
            caption("fig-scatter").to_string(),
        ));
    }
    for r in &d.residuals {
        static_svgs.push((
            format!("fig-residuals-{}", r.sensor),
            svg::histogram_figure(r),
            caption("fig-residuals").to_string(),
        ));
    }
    let json = html::data_json(&d, &embedded, &time_figs, &full_rows);
    let page = html::page(&d, &json, &time_svgs, &static_svgs);
    std::fs::write(&args.output, &page)
        .with_context(|| format!("writing {}", args.output.display()))?;
    if let Some(dir) = &args.figures {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let all = time_svgs
            .iter()
            .map(|(id, (svg, _))| (id, svg))
            .chain(static_svgs.iter().map(|(id, svg, _)| (id, svg)));
        for (id, svg) in all {
            let p = dir.join(format!("{id}.svg"));
            std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
        }
    }
    say(&format!(
        "wrote {} ({} bytes, {} figures) in {:.1} s",
        args.output.display(),
        page.len(),
        time_svgs.len() + static_svgs.len(),
        started.elapsed().as_secs_f64()
    ));
    Ok(())
}

fn caption(id: &str) -> &'static str {
    match id {
        "fig-path" => {
            "The GPS positions in local east/north metres about the first usable fix, coloured by the attitude's heading at each fix; hollow grey: fixes with PDOP at or above the limit (not used as reference). Hover a point for its values."
        }
        "fig-attitude" => {
            "QUEST attitude per epoch (IMU rate) from the raw sensors (red) and the calibrated ones (blue), /attitude/filtered when the run has it (green), the truth of a simulated run (dashed); shaded: ±1σ of each solution."
        }
        "fig-difference" => {
            "Calibrated minus uncalibrated roll, pitch and heading (heading wrapped to ±180°): what the calibration changes."
        }
        "fig-truth-error" => "Estimate minus the simulation's true attitude.",
        "fig-field-norm" => {
            "‖m‖ of the raw magnetometer, ‖h‖ after calibration, and the IGRF-14 magnitude at the reference position (the latest usable fix) at each epoch."
        }
        "fig-gps" => {
            "PDOP and satellites of each fix; fixes at or above the PDOP limit (dashed) are not used."
        }
        "fig-rates" => "Decoded messages per second of each device.",
        "fig-scatter" => {
            "Every sample the calibration used (one dot per pixel cell). Outline: the fitted ellipsoid's projection (raw) and the sphere |h| = H (calibrated); a flat road fills only a band of it."
        }
        "fig-residuals" => {
            "Histogram of ‖h‖ − H over the calibration data, raw and calibrated, against the Gaussian of the sensor's noise σ (a well-fitted calibration matches it)."
        }
        _ => "",
    }
}
