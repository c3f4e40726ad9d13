//! The server against real WebSocket viewers on the loopback: the protocol exchange, lazy
//! channels, a viewer that stops reading (the publisher never waits, drops are counted, the
//! other viewer still gets everything), a viewer that vanishes without a close, and refusals.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Read;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use adsim_foxglove::client::{Advertised, Event, Viewer};
use adsim_foxglove::{ChannelSpec, FoxgloveServer, ServerOptions};

const SCHEMA: &str = r#"{"type":"object","properties":{"n":{"type":"integer"}}}"#;

fn server(options: ServerOptions) -> FoxgloveServer {
    FoxgloveServer::bind(
        "127.0.0.1:0",
        vec![ChannelSpec::json("/a", "test.A", SCHEMA)],
        options,
    )
    .unwrap()
}

fn viewer(s: &FoxgloveServer) -> Viewer {
    Viewer::connect(
        s.local_addr(),
        "foxglove.websocket.v1",
        Duration::from_secs(5),
    )
    .unwrap()
}

/// serverInfo, then the advertisement of the channels known at the connection.
fn hello(v: &mut Viewer) -> Vec<Advertised> {
    match v.next_event().unwrap() {
        Event::ServerInfo(info) => {
            assert!(info["name"].as_str().unwrap().starts_with("adsim "));
            assert_eq!(info["capabilities"], serde_json::json!([]));
            assert!(!info["sessionId"].as_str().unwrap().is_empty());
        }
        e => panic!("expected serverInfo, got {e:?}"),
    }
    match v.next_event().unwrap() {
        Event::Advertise(c) => c,
        e => panic!("expected advertise, got {e:?}"),
    }
}

fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let end = Instant::now() + limit;
    while !done() {
        assert!(Instant::now() < end, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn data(v: &mut Viewer) -> (u32, u64, Vec<u8>) {
    loop {
        match v.next_event().unwrap() {
            Event::Data {
                subscription_id,
                log_time_ns,
                payload,
            } => return (subscription_id, log_time_ns, payload),
            Event::Advertise(_) | Event::Status(..) => {}
            e => panic!("expected data, got {e:?}"),
        }
    }
}

#[test]
fn a_viewer_gets_server_info_the_schemas_and_what_it_subscribed_to() {
    let s = server(ServerOptions::default());
    let mut v = viewer(&s);
    assert_eq!(v.subprotocol, "foxglove.websocket.v1");
    let channels = hello(&mut v);
    assert_eq!(channels.len(), 1);
    let a = &channels[0];
    assert_eq!(
        (
            a.topic.as_str(),
            a.encoding.as_str(),
            a.schema_name.as_str()
        ),
        ("/a", "json", "test.A")
    );
    assert_eq!(a.schema_encoding.as_deref(), Some("jsonschema"));
    assert_eq!(a.schema, SCHEMA);

    v.subscribe(&[(7, a.id)]).unwrap();
    wait_for("the subscription", Duration::from_secs(5), || {
        s.stats().subscriptions == 1
    });
    for n in 0..100u64 {
        assert!(s.publish("/a", 1_000 + n, format!(r#"{{"n":{n}}}"#).as_bytes()));
    }
    for n in 0..100u64 {
        let (sub, t, payload) = data(&mut v);
        assert_eq!((sub, t), (7, 1_000 + n));
        assert_eq!(payload, format!(r#"{{"n":{n}}}"#).into_bytes());
    }
    // Unsubscribed: nothing more on that subscription.
    v.unsubscribe(&[7]).unwrap();
    wait_for("the unsubscription", Duration::from_secs(5), || {
        s.stats().subscriptions == 0
    });
    s.publish("/a", 5, b"{}");
    assert_eq!(s.stats().sent, 100);
    v.close();
    wait_for("the viewer to leave", Duration::from_secs(5), || {
        s.stats().viewers == 0
    });
}

#[test]
fn the_newer_subprotocol_name_is_accepted_and_others_are_refused() {
    let s = server(ServerOptions::default());
    let v = Viewer::connect(s.local_addr(), "foxglove.sdk.v1", Duration::from_secs(5)).unwrap();
    assert_eq!(v.subprotocol, "foxglove.sdk.v1");
    let err = Viewer::connect(s.local_addr(), "chat", Duration::from_secs(5))
        .err()
        .expect("a viewer without the Foxglove subprotocol must be refused");
    assert!(err.contains("400"), "{err}");
}

#[test]
fn topics_are_advertised_on_their_first_message_and_unknown_ones_are_counted() {
    let options = ServerOptions {
        resolver: Some(Box::new(|topic: &str| {
            topic
                .starts_with("/b")
                .then(|| ChannelSpec::schemaless_json(topic))
        })),
        ..ServerOptions::default()
    };
    let s = server(options);
    let mut v = viewer(&s);
    hello(&mut v);
    s.publish("/b1", 1, b"{}");
    s.publish("/zzz", 2, b"{}");
    let b1 = match v.next_event().unwrap() {
        Event::Advertise(c) => c,
        e => panic!("expected the advertisement of /b1, got {e:?}"),
    };
    assert_eq!(b1.len(), 1);
    assert_eq!(b1[0].topic, "/b1");
    assert_eq!(b1[0].schema_encoding, None);
    wait_for("the unknown topic", Duration::from_secs(5), || {
        s.stats().unknown_topic == 1
    });
    // A subscription to a channel never advertised is an error status, not a disconnect.
    v.subscribe(&[(1, 999)]).unwrap();
    match v.next_event().unwrap() {
        Event::Status(2, m) => assert!(m.contains("999"), "{m}"),
        e => panic!("expected an error status, got {e:?}"),
    }
    v.subscribe(&[(1, b1[0].id)]).unwrap();
    wait_for("the subscription", Duration::from_secs(5), || {
        s.stats().subscriptions == 1
    });
    s.publish("/b1", 3, b"[1]");
    assert_eq!(data(&mut v), (1, 3, b"[1]".to_vec()));
    // Unsupported operations are answered, and the connection stays.
    v.send_text(r#"{"op":"getParameters","parameterNames":[]}"#)
        .unwrap();
    match v.next_event().unwrap() {
        Event::Status(1, m) => assert!(m.contains("getParameters"), "{m}"),
        e => panic!("expected a warning status, got {e:?}"),
    }
    s.publish("/b1", 4, b"[2]");
    assert_eq!(data(&mut v), (1, 4, b"[2]".to_vec()));
}

#[test]
fn a_viewer_that_stops_reading_never_stalls_the_publisher_nor_the_other_viewer() {
    let s = server(ServerOptions {
        viewer_queue: 256,
        tap_queue: 1 << 16,
        ..ServerOptions::default()
    });
    let mut stuck = viewer(&s);
    let id = hello(&mut stuck)[0].id;
    stuck.subscribe(&[(1, id)]).unwrap();
    let mut fast = viewer(&s);
    hello(&mut fast);
    fast.subscribe(&[(2, id)]).unwrap();
    wait_for("both subscriptions", Duration::from_secs(5), || {
        s.stats().subscriptions == 2
    });
    // The fast viewer reads everything on its own thread; the publisher keeps within a few
    // hundred messages of it, so its own queue never fills.
    const N: u64 = 20_000;
    let progress = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let reader = {
        let progress = std::sync::Arc::clone(&progress);
        std::thread::spawn(move || {
            let mut last = None;
            for _ in 0..N {
                let (sub, t, payload) = data(&mut fast);
                assert_eq!(sub, 2);
                assert_eq!(payload.len(), 4096);
                if let Some(l) = last {
                    assert!(t > l, "out of order");
                }
                last = Some(t);
                progress.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            progress.load(std::sync::atomic::Ordering::Relaxed)
        })
    };
    // 4 KiB messages to a viewer that reads nothing: its socket buffers and queue fill after a
    // few thousand.
    let payload = vec![b'x'; 4096];
    let mut slowest = Duration::ZERO;
    let started = Instant::now();
    for n in 0..N {
        let t = Instant::now();
        assert!(s.publish("/a", n + 1, &payload));
        slowest = slowest.max(t.elapsed());
        let deadline = Instant::now() + Duration::from_secs(10);
        while progress.load(std::sync::atomic::Ordering::Relaxed) + 128 < n {
            assert!(Instant::now() < deadline, "the fast viewer stalled at {n}");
            std::thread::sleep(Duration::from_micros(200));
        }
    }
    let total = started.elapsed();
    assert_eq!(reader.join().unwrap(), N, "the fast viewer got everything");
    let st = s.stats();
    assert!(
        st.dropped_slow_viewer > 0,
        "the stuck viewer must have had frames dropped: {st:?}"
    );
    assert_eq!(st.dropped_tap_full, 0, "{st:?}");
    assert!(
        slowest < Duration::from_millis(250),
        "one publish took {slowest:?} (total {total:?})"
    );
    println!("{N} publishes in {total:?}, slowest {slowest:?}, {st:?}");
    drop(stuck);
}

#[test]
fn a_viewer_that_vanishes_is_dropped_and_the_next_one_is_served() {
    let s = server(ServerOptions::default());
    let mut v = viewer(&s);
    let id = hello(&mut v)[0].id;
    v.subscribe(&[(1, id)]).unwrap();
    wait_for("the subscription", Duration::from_secs(5), || {
        s.stats().subscriptions == 1
    });
    // Cut without a close frame, with data in flight.
    for n in 0..50 {
        s.publish("/a", n, b"{}");
    }
    let stream: TcpStream = v.into_stream();
    stream.shutdown(std::net::Shutdown::Both).unwrap();
    drop(stream);
    for n in 50..100 {
        s.publish("/a", n, b"{}");
    }
    wait_for(
        "the vanished viewer to be dropped",
        Duration::from_secs(5),
        || {
            let st = s.stats();
            st.viewers == 0 && st.subscriptions == 0
        },
    );
    let mut next = viewer(&s);
    let id = hello(&mut next)[0].id;
    next.subscribe(&[(3, id)]).unwrap();
    wait_for("the new subscription", Duration::from_secs(5), || {
        s.stats().subscriptions == 1
    });
    s.publish("/a", 1234, b"{}");
    assert_eq!(data(&mut next), (3, 1234, b"{}".to_vec()));
    assert_eq!(s.stats().viewers_seen, 2);
}

#[test]
fn viewers_beyond_the_limit_are_refused_and_dropping_the_server_closes_the_others() {
    let s = server(ServerOptions {
        max_viewers: 1,
        ..ServerOptions::default()
    });
    let mut first = viewer(&s);
    hello(&mut first);
    wait_for("the first viewer", Duration::from_secs(5), || {
        s.stats().viewers == 1
    });
    assert!(
        Viewer::connect(s.local_addr(), "foxglove.sdk.v1", Duration::from_secs(5)).is_err(),
        "a second viewer over max_viewers = 1 must be refused"
    );
    drop(s);
    assert_eq!(first.next_event().unwrap(), Event::Closed);
    let mut rest = Vec::new();
    let _ = first.into_stream().read_to_end(&mut rest);
}
