//! `adsim simulate`: a simulated run of the experiment (street) or of an air-bearing table,
//! recorded byte for byte as the live logger records, with the truth in `/truth/…`.

use std::path::PathBuf;

use adsim_io::sim::{Scenario, SimOptions, TruthSource, simulate};
use anyhow::Context;

/// Arguments of `adsim simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file to write (.mcap).
    #[arg(short, long)]
    pub output: PathBuf,
    /// The scenario (the possible values are every scenario the simulator has)
    #[arg(long, default_value = "street", value_parser = ScenarioParser)]
    pub scenario: Scenario,
    /// Seed of every random choice. Seed 0 keeps the paper's calibration as the truth; every
    /// other seed draws the sensors' true biases, scale factors and non-orthogonality from
    /// their datasheet-class spreads (the run's truth says what was drawn). Every seed draws
    /// the local field's departure from IGRF from the typical site's distribution (IGRF
    /// against ground observatories, per N/E/D axis), the reference error the attitude and
    /// the calibration assume by default.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Override where the true calibration comes from: `paper` (DESIGN.md Tables 1 and 2) or
    /// `drawn` (default: paper for seed 0, drawn otherwise).
    #[arg(long, value_parser = parse_truth)]
    pub truth: Option<TruthSource>,
    /// The run's length in seconds (default: the scenario's full length; street 630 s,
    /// table 168 s). Longer runs repeat the round trip / the pose programme.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Leave the GPS out (a run that needs `--site` to process).
    #[arg(long)]
    pub no_gps: bool,
}

fn parse_truth(s: &str) -> Result<TruthSource, String> {
    TruthSource::from_name(s)
        .ok_or_else(|| format!("unknown truth `{s}` (expected paper or drawn)"))
}

/// Parses a scenario by name; its possible values (in the help and in the error for an unknown
/// name) are [`Scenario::ALL`], the one list of scenarios, with their summaries.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ScenarioParser;

impl clap::builder::TypedValueParser for ScenarioParser {
    type Value = Scenario;

    fn parse_ref(
        &self,
        cmd: &clap::Command,
        arg: Option<&clap::Arg>,
        value: &std::ffi::OsStr,
    ) -> Result<Scenario, clap::Error> {
        let names = Scenario::ALL.map(Scenario::name);
        let parser = clap::builder::PossibleValuesParser::new(names);
        let name = parser.parse_ref(cmd, arg, value)?;
        Scenario::from_name(&name).ok_or_else(|| {
            clap::Error::raw(
                clap::error::ErrorKind::InvalidValue,
                format!("unknown scenario `{name}`"),
            )
        })
    }

    fn possible_values(
        &self,
    ) -> Option<Box<dyn Iterator<Item = clap::builder::PossibleValue> + '_>> {
        Some(Box::new(Scenario::ALL.into_iter().map(|s| {
            clap::builder::PossibleValue::new(s.name()).help(s.summary())
        })))
    }
}

/// Runs the simulation.
pub fn run(args: Args) -> anyhow::Result<()> {
    let options = SimOptions {
        scenario: args.scenario,
        seed: args.seed,
        duration_s: args.duration,
        gps: !args.no_gps,
        truth: args.truth,
    };
    eprintln!(
        "simulating {} run (seed {}) into {}",
        args.scenario.name(),
        args.seed,
        args.output.display()
    );
    let mut last = -1;
    let mut progress = |f: f64| {
        let pct = (f * 100.0) as i32;
        if pct / 10 != last / 10 {
            last = pct;
            eprint!("\r  {pct:3}%");
        }
    };
    let s = simulate(&options, &args.output, &mut progress)
        .with_context(|| format!("simulating into {}", args.output.display()))?;
    eprintln!();
    let t = &s.truth;
    println!("run        {}", args.output.display());
    println!(
        "scenario   {} (seed {}), {:.1} s",
        s.scenario.name(),
        s.seed,
        s.duration_s
    );
    println!(
        "frames     mag {} | imu {} | gps {} ({} with PDOP >= 5)",
        s.frames[0], s.frames[1], s.frames[2], s.high_pdop_fixes
    );
    println!(
        "raw bytes  mag {} | imu {} | gps {} (reads {} | {} | {})",
        s.record.raw_bytes[0],
        s.record.raw_bytes[1],
        s.record.raw_bytes[2],
        s.record.raw_messages[0],
        s.record.raw_messages[1],
        s.record.raw_messages[2]
    );
    println!(
        "decoded    mag {} | imu {} | fixes {}; decode errors {} | {} | {}",
        s.record.decoded[0],
        s.record.decoded[1],
        s.record.decoded[2],
        s.record.decode_errors[0],
        s.record.decode_errors[1],
        s.record.decode_errors[2]
    );
    println!(
        "truth      calibration {}",
        match t.source {
            TruthSource::Paper => "the paper's (Tables 1 and 2)",
            TruthSource::Drawn => "drawn from the datasheet-class spreads",
        }
    );
    let m = &t.magnetometer;
    let a = &t.accelerometer;
    println!(
        "truth mag  bias {:.1} {:.1} {:.1} nT, scale {:.5} {:.5} {:.5}, misalignment {:.3} {:.3} {:.3} deg",
        m.bias[0],
        m.bias[1],
        m.bias[2],
        m.scale[0],
        m.scale[1],
        m.scale[2],
        m.misalignment_rad[0].to_degrees(),
        m.misalignment_rad[1].to_degrees(),
        m.misalignment_rad[2].to_degrees()
    );
    println!(
        "truth acc  bias {:.4} {:.4} {:.4} m/s2, scale {:.5} {:.5} {:.5}, misalignment {:.3} {:.3} {:.3} deg",
        a.bias[0],
        a.bias[1],
        a.bias[2],
        a.scale[0],
        a.scale[1],
        a.scale[2],
        a.misalignment_rad[0].to_degrees(),
        a.misalignment_rad[1].to_degrees(),
        a.misalignment_rad[2].to_degrees()
    );
    let an = t.field_anomaly_ned_nt;
    println!(
        "anomaly    {:.0} {:.0} {:.0} nT NED (|{:.0}| nT, plus ±{:.0} nT along the path)",
        an[0],
        an[1],
        an[2],
        (an[0] * an[0] + an[1] * an[1] + an[2] * an[2]).sqrt(),
        t.field_anomaly_ripple_nt
    );
    Ok(())
}
