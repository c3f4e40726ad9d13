//! Arguments shared by the commands that process runs (`calibrate` on a run, `attitude`,
//! `demo`): the reference site, the PDOP limit, the QUEST weights and the noise model.

use adsim_core::geomag::Geodetic;
use adsim_io::align::{AlignConfig, DEFAULT_GPS_VELOCITY_SIGMA_MPS, DEFAULT_PDOP_LIMIT};
use adsim_io::pipeline::{
    AttitudeWeights, DEFAULT_ACCEL_WEIGHT, DEFAULT_MAG_WEIGHT, PipelineConfig, ReferenceSigma,
    SensorNoise,
};

/// `--site LAT,LON,HEIGHT` (degrees, degrees, metres above the WGS-84 ellipsoid).
pub fn parse_site(s: &str) -> Result<Geodetic, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [lat, lon, h] = parts.as_slice() else {
        return Err(format!(
            "expected LAT,LON,HEIGHT (degrees, degrees, metres), got `{s}`"
        ));
    };
    let num = |name: &str, v: &str| {
        v.parse::<f64>()
            .map_err(|_| format!("{name} `{v}` is not a number"))
    };
    let (lat, lon, h) = (
        num("latitude", lat)?,
        num("longitude", lon)?,
        num("height", h)?,
    );
    if !(-90.0..=90.0).contains(&lat) || !lon.is_finite() || !h.is_finite() {
        return Err(format!(
            "site out of range: latitude {lat} must be in [-90, 90], longitude and height finite"
        ));
    }
    Ok(Geodetic {
        lat_deg: lat,
        lon_deg: lon,
        height_m: h,
    })
}

/// A σ: a finite number > 0.
fn parse_sigma(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(v) => Err(format!("must be a finite number > 0, got {v}")),
        Err(_) => Err(format!("`{s}` is not a number")),
    }
}

/// `--reference-sigma-ned-nt N,E,D`: three σ, finite and ≥ 0 (nT).
fn parse_sigma_ned(s: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    let [n, e, d] = parts.as_slice() else {
        return Err(format!("expected N,E,D (three σ in nT), got `{s}`"));
    };
    let num = |name: &str, v: &str| match v.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 0.0 => Ok(x),
        Ok(x) => Err(format!("{name} σ must be a finite number ≥ 0, got {x}")),
        Err(_) => Err(format!("{name} σ `{v}` is not a number")),
    };
    Ok([num("north", n)?, num("east", e)?, num("down", d)?])
}

/// The reference and noise options of run processing.
#[derive(Debug, Clone, clap::Args)]
pub struct ProcessArgs {
    /// Reference position while the run has no usable GPS fix: LAT,LON,HEIGHT (deg, deg, m).
    #[arg(long, value_parser = parse_site, allow_hyphen_values = true)]
    pub site: Option<Geodetic>,
    /// Fixes with PDOP at or above this are not used.
    #[arg(long, default_value_t = DEFAULT_PDOP_LIMIT)]
    pub pdop_limit: f64,
    /// QUEST weight of the magnetometer.
    #[arg(long, default_value_t = DEFAULT_MAG_WEIGHT)]
    pub mag_weight: f64,
    /// QUEST weight of the accelerometer.
    #[arg(long, default_value_t = DEFAULT_ACCEL_WEIGHT)]
    pub accel_weight: f64,
    /// Magnetometer noise per axis, nT.
    #[arg(long, default_value_t = SensorNoise::default().mag_nt)]
    pub mag_noise_nt: f64,
    /// Accelerometer noise per axis, m/s².
    #[arg(long, default_value_t = SensorNoise::default().accel_mps2)]
    pub accel_noise_mps2: f64,
    /// Non-gravitational acceleration allowance per axis, m/s².
    #[arg(long, default_value_t = SensorNoise::default().accel_dynamic_mps2)]
    pub accel_dynamic_mps2: f64,
    /// Local field minus IGRF, nT, the same σ on every axis. Default: the per-axis σ of
    /// --reference-sigma-ned-nt.
    #[arg(long, conflicts_with = "reference_sigma_ned_nt")]
    pub reference_sigma_nt: Option<f64>,
    /// Local field minus IGRF per NED axis, N,E,D in nT (default 87,73,114: IGRF against
    /// ground observatories, Beggan et al. 2022; raise them next to buildings or steel).
    #[arg(long, value_parser = parse_sigma_ned, value_name = "N,E,D")]
    pub reference_sigma_ned_nt: Option<[f64; 3]>,
    /// σ per axis of the GPS velocity, m/s: the vehicle's acceleration from it goes into the
    /// accelerometer's reference (QUEST and the filter).
    #[arg(long, default_value_t = DEFAULT_GPS_VELOCITY_SIGMA_MPS, value_parser = parse_sigma)]
    pub gps_velocity_sigma_mps: f64,
    /// Take the accelerometer's reference as at rest, (0, 0, -g), even when the GPS velocity
    /// shows the vehicle accelerating (as before this option existed).
    #[arg(long)]
    pub no_vehicle_acceleration: bool,
}

impl ProcessArgs {
    /// The aligner configuration.
    pub fn align(&self) -> AlignConfig {
        AlignConfig {
            site: self.site,
            pdop_limit: self.pdop_limit,
            gps_velocity_sigma_mps: self.gps_velocity_sigma_mps,
            vehicle_acceleration: if self.no_vehicle_acceleration {
                None
            } else {
                AlignConfig::default().vehicle_acceleration
            },
            ..AlignConfig::default()
        }
    }

    /// The pipeline configuration (without calibration).
    pub fn pipeline(&self) -> PipelineConfig {
        PipelineConfig {
            align: self.align(),
            weights: AttitudeWeights {
                mag: self.mag_weight,
                accel: self.accel_weight,
            },
            noise: SensorNoise {
                mag_nt: self.mag_noise_nt,
                accel_mps2: self.accel_noise_mps2,
                accel_dynamic_mps2: self.accel_dynamic_mps2,
            },
            reference_sigma: self.reference_sigma(),
            ..PipelineConfig::default()
        }
    }

    /// The reference field's σ: isotropic with `--reference-sigma-nt`, else per axis
    /// (`--reference-sigma-ned-nt` or the default).
    pub fn reference_sigma(&self) -> ReferenceSigma {
        match (self.reference_sigma_nt, self.reference_sigma_ned_nt) {
            (Some(x), _) => ReferenceSigma::isotropic(x),
            (None, Some(ned)) => ReferenceSigma::per_axis(ned),
            (None, None) => ReferenceSigma::default(),
        }
    }
}

impl Default for ProcessArgs {
    fn default() -> Self {
        ProcessArgs {
            site: None,
            pdop_limit: DEFAULT_PDOP_LIMIT,
            mag_weight: DEFAULT_MAG_WEIGHT,
            accel_weight: DEFAULT_ACCEL_WEIGHT,
            mag_noise_nt: SensorNoise::default().mag_nt,
            accel_noise_mps2: SensorNoise::default().accel_mps2,
            accel_dynamic_mps2: SensorNoise::default().accel_dynamic_mps2,
            reference_sigma_nt: None,
            reference_sigma_ned_nt: None,
            gps_velocity_sigma_mps: DEFAULT_GPS_VELOCITY_SIGMA_MPS,
            no_vehicle_acceleration: false,
        }
    }
}
