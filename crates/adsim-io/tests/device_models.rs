//! The device models of `adsim_io::sim::device`: their behaviour on the line against the
//! manuals' command tables (docs/protocols.md §1.5, §2, §3.1), read back with the logger's own
//! parsers, and their physics against the noise levels they claim.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_io::decode::Decoder;
use adsim_io::hmr2300::{self, Hmr2300Config, Hmr2300Decoder, OutputFormat, Reply, parse_reply};
use adsim_io::run::Truth;
use adsim_io::sim::Scenario;
use adsim_io::sim::device::hmr2300::Hmr2300Device;
use adsim_io::sim::device::imu400::{Imu400Device, Imu400Physics};
use adsim_io::sim::device::z12::{Z12Device, Z12Physics};
use adsim_io::sim::device::{DeviceModel, World};
use adsim_io::sim::trajectory::Trajectory;
use adsim_io::xbow::{self, Imu400Decoder, ImuConfig};
use adsim_io::z12::command::{Reply as Z12Reply, default_setup};
use adsim_io::z12::{Sentence, Z12Decoder};
use rand::{SeedableRng, rngs::StdRng};

fn world(scenario: Scenario, seed: u64) -> World {
    let trajectory = Trajectory::for_scenario(scenario, seed);
    World {
        duration_s: trajectory.natural_duration_s(),
        trajectory,
        truth: Truth::seeded(seed),
        start_unix_ns: 1_317_219_255_000_000_000,
        decimal_year: 2011.74,
    }
}

fn replies(bytes: &[u8]) -> Vec<Reply> {
    bytes
        .split(|&b| b == b'\r')
        .filter(|l| !l.is_empty())
        .map(|l| parse_reply(l).unwrap())
        .collect()
}

#[test]
fn the_hmr2300_answers_the_loggers_setup_as_the_manual_says() {
    let w = world(Scenario::Table, 3);
    let mut d = Hmr2300Device::new(&w, 3).unwrap();
    // Power-up: polled and silent.
    assert_eq!(d.next_output_s(), None);
    let mut out = Vec::new();
    for c in Hmr2300Config::default()
        .setup_commands()
        .unwrap()
        .as_slice()
    {
        d.receive(&w, 1.0, c.encode().unwrap().as_bytes(), &mut out)
            .unwrap();
    }
    assert_eq!(
        replies(&out),
        [
            Reply::Ok,
            Reply::AsciiOn,
            Reply::Ok,
            Reply::Ok,
            Reply::Ok,
            Reply::ZeroOff,
            Reply::Ok,
            Reply::AveragingOff,
        ]
    );
    // `*00C`: streaming at the 50 samples/s set, from now.
    assert_eq!(d.next_output_s(), Some(1.0));
    let mut lines = Vec::new();
    for _ in 0..3 {
        d.output(&w, &mut lines).unwrap();
    }
    assert!((d.next_output_s().unwrap() - 1.06).abs() < 1e-9);
    assert_eq!(lines.len(), 3 * hmr2300::ASCII_FRAME_LEN);
    let frames: Vec<_> = Hmr2300Decoder::new().feed(&lines).collect();
    assert_eq!(frames.len(), 3);
    for f in frames {
        let n = f.unwrap().sample.field_in_sensor_nt();
        let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        assert!((5_000.0..60_000.0).contains(&norm), "{norm}");
    }
    // Esc stops the stream.
    d.receive(&w, 2.0, &[0x1B], &mut out).unwrap();
    assert_eq!(d.next_output_s(), None);
}

#[test]
fn the_hmr2300_protects_its_settings_and_ignores_other_addresses() {
    let w = world(Scenario::Table, 3);
    let mut d = Hmr2300Device::new(&w, 3).unwrap();
    let mut ask = |bytes: &[u8]| {
        let mut out = Vec::new();
        d.receive(&w, 0.5, bytes, &mut out).unwrap();
        out
    };
    assert_eq!(ask(b"*00B\r"), b"WE OFF\r");
    assert_eq!(ask(b"*00WE\r*00B\r"), b"OK\rBINARY ON\r");
    // One WE covers one command.
    assert_eq!(ask(b"*00R=50\r"), b"WE OFF\r");
    assert_eq!(ask(b"*00WE\r*00R=55\r"), b"OK\rRe-enter\r");
    assert_eq!(ask(b"*07P\r"), b"");
    assert_eq!(ask(b"*00XYZ\r"), b"Re-enter\r");
    assert_eq!(ask(b"*00#123456789012\r"), b"Re-enter\r");
    assert_eq!(ask(b"*99ID=\r"), b"ID= 00\r");
    assert_eq!(ask(b"*99WE\r*99!BR=F\r"), b"OK\rOK\rBAUD= 19,200\r");
    // Binary now: a poll gives one 7-byte frame.
    assert_eq!(ask(b"*00P\r").len(), hmr2300::BINARY_FRAME_LEN);
    let q = ask(b"*00Q\r");
    let [Reply::Query(q)] = replies(&q)[..] else {
        panic!("{q:?}");
    };
    assert_eq!(q.format, Some(OutputFormat::Binary));
    assert_eq!(q.continuous, Some(false));
    assert_eq!(q.baud, Some(19_200));
    assert_eq!(q.device_id, Some(0));
}

#[test]
fn the_imu400_answers_its_single_byte_commands() {
    let w = world(Scenario::Table, 3);
    let mut d = Imu400Device::new(&w, 3).unwrap();
    let mut ask = |bytes: &[u8]| {
        let mut out = Vec::new();
        d.receive(&w, 0.5, bytes, &mut out).unwrap();
        out
    };
    let setup: Vec<u8> = xbow::setup_commands(xbow::ImuMode::Scaled, true)
        .iter()
        .map(|c| c.byte())
        .collect();
    // G (a packet, in the power-up voltage mode), R → H, c → C, P (no reply).
    let out = ask(&setup);
    assert_eq!(out.len(), xbow::PACKET_LEN + 2);
    assert_eq!(&out[xbow::PACKET_LEN..], b"HC");
    let packet = ask(b"G");
    let decoded: Vec<_> = Imu400Decoder::new().feed(&packet).collect();
    let sample = ImuConfig::default().to_sample(decoded[0].as_ref().unwrap());
    // The true specific force 1 ms after the poll, through the accelerometer's true
    // calibration: equal within the noise (0.01 m/s²) and the packet's resolution.
    let truth = w.truth.accelerometer.params().distort(
        &w.trajectory
            .state(0.5 + adsim_io::sim::device::imu400::POLL_TO_SAMPLE_S)
            .specific_force_in_body_mps2,
    );
    let f = sample.specific_force_mps2;
    for i in 0..3 {
        assert!((f[i] - truth[i]).abs() < 0.05, "{f:?} vs {truth:?}");
    }
    assert!(ask(b"x").is_empty());
    assert_eq!(
        xbow::parse_serial_number(&ask(b"S")).unwrap(),
        adsim_io::sim::device::imu400::SERIAL_NUMBER
    );
    let v = ask(b"v");
    assert!(xbow::parse_version(&v).unwrap().starts_with("IMU400"));
    // C streams, G stops the stream.
    ask(b"C");
    assert_eq!(d.next_output_s(), Some(0.5));
    let mut out = Vec::new();
    d.receive(&w, 0.6, b"G", &mut out).unwrap();
    assert_eq!(d.next_output_s(), None);
}

/// `adsim emulate --speed N`: the host's clock runs N times slower than the simulation, so the
/// rates it reads are N times the simulated ones (the same noise draws otherwise).
#[test]
fn the_imu400_rates_are_per_host_second_at_emulation_speed() {
    let w = world(Scenario::TableSlew, 2);
    let rate_at = |scale: f64| {
        let mut d = Imu400Device::new(&w, 2).unwrap().with_time_scale(scale);
        let mut out = Vec::new();
        d.receive(&w, 0.0, b"c", &mut out).unwrap();
        let mut packet = Vec::new();
        d.receive(&w, 20.0, b"G", &mut packet).unwrap();
        let decoded: Vec<_> = Imu400Decoder::new().feed(&packet).collect();
        ImuConfig::default()
            .to_sample(decoded[0].as_ref().unwrap())
            .rate_rps
    };
    let (one, three) = (rate_at(1.0), rate_at(3.0));
    let norm = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(norm(one) > 0.05, "the table turns at 20 s: {one:?}");
    for i in 0..3 {
        // within the packet's resolution (about 0.005 °/s per count at the default range)
        assert!(
            (three[i] - 3.0 * one[i]).abs() < 1e-3,
            "{three:?} vs 3 × {one:?}"
        );
    }
}

#[test]
fn the_z12_acknowledges_the_loggers_setup_and_streams_what_is_on() {
    let w = world(Scenario::Street, 1);
    let mut d = Z12Device::new(&w, 1, 3);
    let mut out = Vec::new();
    for line in default_setup('A').unwrap() {
        d.receive(&w, 0.1, line.as_bytes(), &mut out).unwrap();
    }
    d.receive(&w, 0.1, b"$PASHQ,GGA\r\n$GPGGA,nonsense\r\n", &mut out)
        .unwrap();
    let sentences: Vec<Sentence> = Z12Decoder::new().feed(&out).map(Result::unwrap).collect();
    let got: Vec<Z12Reply> = sentences
        .iter()
        .map(|s| Z12Reply::from_sentence(s).unwrap())
        .collect();
    assert!(matches!(got[0], Z12Reply::Rid(_)));
    assert_eq!(got[1..6], vec![Z12Reply::Ack; 5][..], "{got:?}");
    assert_eq!(got.len(), 7);
    assert_eq!(got[6], Z12Reply::Nak);

    let epoch = |d: &mut Z12Device| {
        let mut out = Vec::new();
        d.output(&w, &mut out).unwrap();
        let mut dec = Z12Decoder::new();
        let s: Vec<Sentence> = dec.feed(&out).map(Result::unwrap).collect();
        s.iter().map(Sentence::type_name).collect::<Vec<String>>()
    };
    let first = d.next_output_s().unwrap();
    assert_eq!(epoch(&mut d).len(), 3);
    assert!((d.next_output_s().unwrap() - first - 1.0).abs() < 1e-9);
    let mut out = Vec::new();
    d.receive(
        &w,
        2.0,
        b"$PASHS,NME,GSA,A,OFF\r\n$PASHS,NME,PER,2\r\n",
        &mut out,
    )
    .unwrap();
    let names = epoch(&mut d);
    assert_eq!(names.len(), 2, "{names:?}");
    assert!(names.iter().all(|n| !n.contains("GSA")), "{names:?}");
    assert!((d.next_output_s().unwrap() - first - 3.0).abs() < 1e-9);
}

/// The noise the models add is the noise the truth states: the IMU's accelerometer and gyro
/// errors (before the packet's quantisation) and the GPS position errors, normalised by their
/// σ, have unit variance (2000 draws each: ±6 % at 2σ).
#[test]
fn the_models_noise_is_the_truths() {
    let w = world(Scenario::Table, 5);
    let mut rng = StdRng::seed_from_u64(11);
    let mut imu = Imu400Physics::new(&w, &mut rng).unwrap();
    let cal = w.truth.accelerometer.params();
    let (mut sa, mut sg, mut n) = (0.0, 0.0, 0.0);
    for k in 0..2000 {
        let t = 0.05 * f64::from(k);
        let r = imu.read(&w, t, &mut rng);
        let f_true = cal.distort(&r.state.specific_force_in_body_mps2);
        let rate_true =
            r.state.rate_in_body_rps + adsim_core::math::Vector3::from(w.truth.gyro_bias_rps);
        for i in 0..3 {
            sa +=
                ((r.sample.specific_force_mps2[i] - f_true[i]) / w.truth.accel_noise_mps2).powi(2);
            sg += ((r.sample.rate_rps[i] - rate_true[i]) / w.truth.gyro_noise_rps).powi(2);
            n += 1.0;
        }
    }
    for v in [sa / n, sg / n] {
        assert!((0.94..1.06).contains(&v), "normalised variance {v}");
    }

    let w = world(Scenario::Street, 5);
    let gps = Z12Physics::new(&w, 5, 3);
    let (mut s2, mut n) = (0.0, 0.0);
    for k in 0..2000 {
        let t = f64::from(k % 600);
        let r = gps.read(&w, t, 0, &mut rng);
        let hdop = r.fix.hdop.unwrap();
        let sigma = adsim_io::sim::truth::GPS_UERE_M * hdop;
        let north_m = (r.fix.lat_deg - r.state.lat_deg).to_radians()
            * adsim_io::sim::device::z12::EARTH_RADIUS_M;
        s2 += (north_m / sigma).powi(2);
        n += 1.0;
        assert_eq!(r.fix.usable, r.pdop < 5.0);
    }
    assert!(
        (0.9..1.1).contains(&(s2 / n)),
        "normalised variance {}",
        s2 / n
    );
}
