//! The live status line on stderr: attitude ± σ (the filter's when it runs, else calibrated,
//! else raw QUEST), each device's rate and error count, fix and PDOP. Redrawn in place at most 5 times a second on a terminal; a plain line every second
//! otherwise (a log file or a pipe).

use std::io::Write;
use std::time::{Duration, Instant};

use adsim_io::engine::session::LiveEpoch;
use adsim_io::record::RecordStats;
use adsim_io::run::Device;
use adsim_io::z12::GpsFix;

/// The status line's state.
pub struct Status {
    tty: bool,
    devices: Vec<Device>,
    last_draw: Instant,
    last_counts: [u64; 3],
    last_errors: [u64; 3],
    rates_hz: [f64; 3],
    attitude: Option<(&'static str, [f64; 3], [f64; 3])>,
    fix: Option<(bool, Option<f64>, Option<u8>)>,
    drawn: bool,
    down: [bool; 3],
}

impl Status {
    /// For these devices; `tty` when stderr is a terminal.
    pub fn new(tty: bool, devices: &[Device]) -> Status {
        Status {
            tty,
            devices: devices.to_vec(),
            last_draw: Instant::now(),
            last_counts: [0; 3],
            last_errors: [0; 3],
            rates_hz: [0.0; 3],
            attitude: None,
            fix: None,
            drawn: false,
            down: [false; 3],
        }
    }

    /// The latest attitude.
    pub fn attitude(&mut self, e: &LiveEpoch) {
        if let Some(f) = e.filtered.as_ref().and_then(|f| f.estimate.as_ref()) {
            self.attitude = Some(("filt", f.euler_deg(), f.euler_std_rad.map(f64::to_degrees)));
            return;
        }
        let o = &e.output;
        let pick = match &o.calibrated {
            Some(Ok(c)) => Some(("cal", c)),
            _ => o.uncalibrated.as_ref().ok().map(|u| ("raw", u)),
        };
        if let Some((what, e)) = pick {
            self.attitude = Some((what, e.euler_deg(), e.euler_std_rad.map(f64::to_degrees)));
        }
    }

    /// The latest fix.
    pub fn fix(&mut self, f: &GpsFix) {
        self.fix = Some((f.usable, f.pdop, f.satellites));
    }

    /// A device's port closed after a failure, or could not be opened: DOWN until it opens.
    pub fn disconnected(&mut self, d: Device) {
        self.down[d.index()] = true;
    }

    /// A device's port is open (again).
    pub fn connected(&mut self, d: Device) {
        self.down[d.index()] = false;
    }

    /// Redraws when due.
    pub fn tick(&mut self, stats: &RecordStats) {
        let period = if self.tty {
            Duration::from_millis(200)
        } else {
            Duration::from_secs(1)
        };
        let dt = self.last_draw.elapsed();
        if dt < period {
            return;
        }
        for i in 0..3 {
            let n = stats.decoded[i];
            let inst = (n - self.last_counts[i].min(n)) as f64 / dt.as_secs_f64();
            // Smooth over about a second.
            let a = (dt.as_secs_f64()).min(1.0);
            self.rates_hz[i] += a * (inst - self.rates_hz[i]);
            self.last_counts[i] = n;
            self.last_errors[i] = stats.decode_errors[i];
        }
        self.last_draw = Instant::now();
        let line = self.line();
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = write!(err, "\r\x1b[K{line}");
        } else {
            let _ = writeln!(err, "{line}");
        }
        let _ = err.flush();
        self.drawn = true;
    }

    fn line(&self) -> String {
        let mut s = match self.attitude {
            Some((what, e, sd)) => format!(
                "{what} roll {:6.2}±{:.2} pitch {:6.2}±{:.2} heading {:6.2}±{:.2}°",
                e[0], sd[0], e[1], sd[1], e[2], sd[2]
            ),
            None => "attitude —".to_string(),
        };
        for d in &self.devices {
            let i = d.index();
            if self.down[i] {
                s.push_str(&format!(" | {} DOWN", d.name()));
            } else {
                s.push_str(&format!(
                    " | {} {:.1} Hz err {}",
                    d.name(),
                    self.rates_hz[i],
                    self.last_errors[i]
                ));
            }
            if *d == Device::Gps {
                match self.fix {
                    Some((usable, pdop, sats)) => s.push_str(&format!(
                        " fix {} PDOP {} sats {}",
                        if usable { "ok" } else { "unusable" },
                        pdop.map_or("—".into(), |p| format!("{p:.1}")),
                        sats.map_or("—".into(), |n| n.to_string())
                    )),
                    None => s.push_str(" no fix"),
                }
            }
        }
        s
    }

    /// Clears the in-place line before other output.
    pub fn clear(&mut self) {
        if self.tty && self.drawn {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[K");
            let _ = err.flush();
            self.drawn = false;
        }
    }
}

/// User + system CPU time of this process (s), from /proc/self/stat (Linux).
pub fn cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = text.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of stat(5); here index 11 and 12.
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    // Clock ticks: 100 on every Linux this runs on (USER_HZ).
    Some((utime + stime) / 100.0)
}

/// Peak resident memory (KiB), from /proc/self/status `VmHWM` (Linux).
pub fn peak_rss_kib() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}
