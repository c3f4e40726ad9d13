//! `adsim foxglove`: a recorded run served to Foxglove over its WebSocket protocol at the pace
//! it was recorded (or `--speed` times faster), and the `--foxglove` server of `adsim live`.
//!
//! In Foxglove: "Open connection" → "Foxglove WebSocket" → `ws://127.0.0.1:8765`, then import
//! the layout `data/foxglove-layout.json` (see the README). The channels, schemas and payloads
//! are the run's own (JSON with JSON Schemas, `adsim-io`'s `run::schema`); the server is
//! `adsim-foxglove`. It listens on 127.0.0.1 unless told another address: a logger on a lab
//! network serves no one by accident.

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use adsim_foxglove::{ChannelSpec, FoxgloveServer, ServerOptions, Stats};
use adsim_io::run::{RunReader, TopicKind, schema};
use anyhow::{Context, bail};

/// The default address: this machine only, Foxglove's usual port.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Arguments of `adsim foxglove`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The run file (.mcap).
    pub run: PathBuf,
    /// Where to listen: HOST:PORT, or PORT alone for 127.0.0.1:PORT (0.0.0.0:PORT serves
    /// every network the machine is on).
    #[arg(long, default_value = DEFAULT_ADDR, value_name = "HOST:PORT")]
    pub addr: String,
    /// Play this many times faster than recorded.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Start playing at once instead of waiting for a viewer's first subscription.
    #[arg(long)]
    pub no_wait: bool,
    /// Play the run again from its start when it ends, until interrupted.
    #[arg(long = "loop")]
    pub repeat: bool,
}

/// `--addr` / `--foxglove`: HOST:PORT, or a bare PORT on 127.0.0.1.
pub fn parse_addr(s: &str) -> anyhow::Result<SocketAddr> {
    let s = s.trim();
    if !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) {
        let port: u16 = s
            .parse()
            .with_context(|| format!("`{s}`: not a port number (0..65535)"))?;
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    s.to_socket_addrs()
        .with_context(|| format!("`{s}`: expected HOST:PORT (e.g. {DEFAULT_ADDR}) or PORT"))?
        .next()
        .with_context(|| format!("`{s}`: the host has no address"))
}

/// The channel of a run topic: its schema as the run writer stores it (a topic adsim does not
/// know is stored, and served, as `adsim.Truth`, any JSON object).
pub fn run_channel(topic: &str) -> Option<ChannelSpec> {
    let def = TopicKind::of(topic).schema().unwrap_or(schema::TRUTH);
    Some(ChannelSpec::json(topic, def.name, def.json))
}

fn bind(addr: &str, source: &str, channels: Vec<ChannelSpec>) -> anyhow::Result<FoxgloveServer> {
    let addr = parse_addr(addr)?;
    let mut options = ServerOptions {
        resolver: Some(Box::new(run_channel)),
        ..ServerOptions::default()
    };
    options.metadata.insert("source".into(), source.into());
    FoxgloveServer::bind(addr, channels, options)
        .with_context(|| format!("listening on {addr} for Foxglove"))
}

fn summary(addr: SocketAddr, s: &Stats) -> String {
    format!(
        "ws://{addr}: {} viewers, {} messages sent, {} dropped for slow viewers, {} dropped (queue full)",
        s.viewers_seen, s.sent, s.dropped_slow_viewer, s.dropped_tap_full
    )
}

/// The `--foxglove` server of `adsim live`: everything the run writer writes is offered to it.
pub struct LiveServer {
    server: FoxgloveServer,
}

impl LiveServer {
    /// Listens on `addr`.
    pub fn bind(addr: &str) -> anyhow::Result<LiveServer> {
        // Channels are advertised as they first appear in the run.
        let server = bind(addr, "adsim live", Vec::new())?;
        eprintln!(
            "foxglove: serving the run live on ws://{} (Foxglove: Open connection → Foxglove WebSocket)",
            server.local_addr()
        );
        Ok(LiveServer { server })
    }

    /// The live session's message tap: a bounded queue whose messages a small thread hands to
    /// the server (the session's and the server's message types are each their crate's own).
    pub fn session_tap(
        &self,
    ) -> std::sync::mpsc::SyncSender<adsim_io::engine::session::TapMessage> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<adsim_io::engine::session::TapMessage>(4096);
        let publisher = self.server.publisher();
        std::thread::spawn(move || {
            for m in rx {
                publisher.publish(&m.topic, m.log_time_ns, &m.data);
            }
        });
        tx
    }

    /// One line for the end of the run (after the last messages reached the viewers' queues).
    pub fn summary(&self) -> String {
        self.server.settle(Duration::from_millis(500));
        summary(self.server.local_addr(), &self.server.stats())
    }
}

/// The channels of the run's JSON topics, in topic order.
fn json_channels(run: &std::path::Path) -> anyhow::Result<Vec<ChannelSpec>> {
    let mut reader =
        RunReader::open(run).with_context(|| format!("opening run {}", run.display()))?;
    let mut topics = std::collections::BTreeSet::new();
    while let Some(item) = reader.next_raw() {
        if let Ok(raw) = item
            && raw.message_encoding == "json"
            && !topics.contains(&raw.topic)
        {
            topics.insert(raw.topic);
        }
    }
    Ok(topics.iter().filter_map(|t| run_channel(t)).collect())
}

/// Runs `adsim foxglove`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.speed.is_finite() && args.speed > 0.0) {
        bail!("--speed must be a positive number, got {}", args.speed);
    }
    // A viewer subscribes to what is advertised, so every channel is advertised before the
    // playback starts: one pass over the file finds them (and fails early on a file that is
    // not a run).
    let channels = json_channels(&args.run)?;
    if channels.is_empty() {
        bail!("{}: no JSON channel to serve", args.run.display());
    }
    let stop = Arc::new(AtomicBool::new(false));
    crate::live::signals::install(Arc::clone(&stop)).context("installing the signal handler")?;
    let server = bind(&args.addr, &args.run.display().to_string(), channels)?;
    let addr = server.local_addr();
    eprintln!(
        "serving {} on ws://{addr} (Foxglove: Open connection → Foxglove WebSocket); Ctrl-C ends",
        args.run.display()
    );
    if !args.no_wait {
        eprintln!("waiting for a viewer to subscribe");
        while server.stats().subscriptions == 0 {
            if stop.load(Ordering::SeqCst) {
                println!("foxglove   {}", summary(addr, &server.stats()));
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // Foxglove subscribes panel by panel: give the rest of the layout a moment.
        std::thread::sleep(Duration::from_millis(500));
    }
    let started = Instant::now();
    let (mut messages, mut skipped, mut bad) = (0u64, 0u64, 0u64);
    'passes: loop {
        let mut reader = RunReader::open(&args.run)
            .with_context(|| format!("opening run {}", args.run.display()))?;
        let pass_start = Instant::now();
        let mut first_ns = None;
        while let Some(item) = reader.next_raw() {
            let raw = match item {
                Ok(raw) => raw,
                Err(_) => {
                    bad += 1;
                    continue;
                }
            };
            if raw.message_encoding != "json" {
                skipped += 1;
                continue;
            }
            let first = *first_ns.get_or_insert(raw.log_time_ns);
            let offset_s = raw.log_time_ns.saturating_sub(first).max(0) as f64 * 1e-9;
            let due = pass_start + Duration::from_secs_f64(offset_s / args.speed);
            loop {
                if stop.load(Ordering::SeqCst) {
                    break 'passes;
                }
                let now = Instant::now();
                if now >= due {
                    break;
                }
                std::thread::sleep((due - now).min(Duration::from_millis(100)));
            }
            let t = u64::try_from(raw.log_time_ns).unwrap_or(0);
            server.publish(&raw.topic, t, &raw.data);
            messages += 1;
        }
        if let Some(t) = reader.truncated() {
            eprintln!("warning: {t}; served the messages before the cut");
        }
        if !args.repeat || stop.load(Ordering::SeqCst) {
            break;
        }
    }
    // Let the last frames reach the viewers before the server closes.
    server.settle(Duration::from_millis(500));
    std::thread::sleep(Duration::from_millis(300));
    println!("run        {}", args.run.display());
    println!(
        "served     {messages} messages in {:.1} s at speed {}{}{}",
        started.elapsed().as_secs_f64(),
        args.speed,
        if skipped > 0 {
            format!(", {skipped} not JSON skipped")
        } else {
            String::new()
        },
        if bad > 0 {
            format!(", {bad} unreadable skipped")
        } else {
            String::new()
        }
    );
    println!("foxglove   {}", summary(addr, &server.stats()));
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    #[test]
    fn addresses_default_to_this_machine_only() {
        assert_eq!(
            parse_addr("8765").unwrap(),
            "127.0.0.1:8765".parse().unwrap()
        );
        assert_eq!(
            parse_addr("0.0.0.0:9000").unwrap(),
            "0.0.0.0:9000".parse().unwrap()
        );
        assert!(parse_addr("99999").is_err());
        assert!(parse_addr("nohost").is_err());
    }

    #[test]
    fn run_topics_are_served_with_the_schemas_the_file_stores() {
        let c = run_channel("/gps/location").unwrap();
        assert_eq!(c.schema_name, "foxglove.LocationFix");
        assert_eq!(c.schema_encoding, "jsonschema");
        assert_eq!(c.schema, schema::LOCATION_FIX.json);
        assert_eq!(
            run_channel("/attitude/calibrated").unwrap().schema_name,
            "adsim.Attitude"
        );
        assert_eq!(
            run_channel("/tf").unwrap().schema_name,
            "foxglove.FrameTransform"
        );
        assert_eq!(
            run_channel("/somewhere").unwrap().schema_name,
            "adsim.Truth"
        );
    }
}
