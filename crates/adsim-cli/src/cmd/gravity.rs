//! `adsim gravity`: WGS-84 normal gravity at a latitude and height.

use anyhow::Context as _;
use std::io::Write as _;

use adsim_core::geomag::normal_gravity_mps2;

use crate::output::{Format, print_json};

/// Arguments of `adsim gravity`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Geodetic latitude, degrees (-90..=90).
    #[arg(long, allow_negative_numbers = true, value_name = "DEG")]
    pub lat: f64,
    /// Height above the WGS-84 ellipsoid, metres (-20 000..=50 000).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "M",
        default_value_t = 0.0
    )]
    pub height: f64,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

/// Evaluates normal gravity and prints it.
pub fn run(args: Args) -> anyhow::Result<()> {
    let g = normal_gravity_mps2(args.lat, args.height).with_context(|| {
        format!(
            "normal gravity at --lat {} --height {}",
            args.lat, args.height
        )
    })?;
    match args.format {
        Format::Json => print_json(&serde_json::json!({
            "gravity_mps2": g,
            "lat_deg": args.lat,
            "height_m": args.height,
            "model": "WGS-84 normal gravity (Somigliana, second-order height correction)",
        })),
        Format::Text => {
            let mut out = std::io::stdout().lock();
            writeln!(
                out,
                "WGS-84 normal gravity at {}°, {} m",
                args.lat, args.height
            )?;
            writeln!(out, "gravity  {g:.10} m/s²")?;
            Ok(())
        }
    }
}
