//! `adsim field`: the IGRF-14 geomagnetic field at a position and time.

use anyhow::Context as _;
use std::io::Write as _;

use adsim_core::geomag::{Geodetic, igrf};
use adsim_core::time::parse_time;

use crate::output::{Format, print_json};

/// Arguments of `adsim field`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Geodetic latitude, degrees (north positive, -90..=90).
    #[arg(long, allow_negative_numbers = true, value_name = "DEG")]
    pub lat: f64,
    /// Longitude, degrees (east positive).
    #[arg(long, allow_negative_numbers = true, value_name = "DEG")]
    pub lon: f64,
    /// Height above the WGS-84 ellipsoid (GPS height), metres.
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "M",
        default_value_t = 0.0
    )]
    pub height: f64,
    /// UTC time: an ISO 8601 date (2011-06-01), date-time (2011-06-01T12:00:00Z), or a decimal
    /// year (2011.4137). Valid 1900.0..=2030.0.
    #[arg(long, value_name = "T")]
    pub time: String,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

/// Evaluates IGRF-14 and prints the field.
pub fn run(args: Args) -> anyhow::Result<()> {
    let decimal_year = parse_time(&args.time).with_context(|| format!("--time {:?}", args.time))?;
    let position = Geodetic::new(args.lat, args.lon, args.height);
    let field = igrf(&position, decimal_year).with_context(|| {
        format!(
            "IGRF-14 at --lat {} --lon {} --height {} --time {:?}",
            args.lat, args.lon, args.height, args.time
        )
    })?;
    let b = field.in_ned_nt;
    match args.format {
        Format::Json => print_json(&serde_json::json!({
            "north_nt": b.x,
            "east_nt": b.y,
            "down_nt": b.z,
            "total_nt": field.total_nt,
            "horizontal_nt": field.horizontal_nt,
            "declination_deg": field.declination_deg(),
            "inclination_deg": field.inclination_deg(),
            "lat_deg": args.lat,
            "lon_deg": args.lon,
            "height_m": args.height,
            "decimal_year": decimal_year,
            "model": "IGRF-14",
        })),
        Format::Text => {
            let mut out = std::io::stdout().lock();
            writeln!(
                out,
                "IGRF-14 at {}°, {}°, {} m (WGS-84), decimal year {decimal_year:.6}",
                args.lat, args.lon, args.height
            )?;
            writeln!(out, "north        {:>12.2} nT", b.x)?;
            writeln!(out, "east         {:>12.2} nT", b.y)?;
            writeln!(out, "down         {:>12.2} nT", b.z)?;
            writeln!(
                out,
                "total        {:>12.2} nT  ({:.2} mG)",
                field.total_nt,
                field.total_nt / 100.0
            )?;
            writeln!(out, "horizontal   {:>12.2} nT", field.horizontal_nt)?;
            writeln!(out, "declination  {:>12.3} °", field.declination_deg())?;
            writeln!(out, "inclination  {:>12.3} °", field.inclination_deg())?;
            Ok(())
        }
    }
}
