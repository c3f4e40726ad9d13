//! # adsim-foxglove
//!
//! A Foxglove WebSocket server for adsim: the channels of a run, live while the logger records
//! (`adsim live --foxglove 127.0.0.1:8765`) or from a recorded file at its pace
//! (`adsim foxglove run.mcap`), to the Foxglove app's "Open connection → Foxglove WebSocket".
//!
//! It speaks the read-only part of protocol v1 ([`protocol`]): `serverInfo`, `advertise` with
//! each channel's JSON Schema, `subscribe`/`unsubscribe` and binary message-data frames, under
//! either subprotocol name (`foxglove.sdk.v1`, `foxglove.websocket.v1`).
//!
//! **Design decision:** a blocking `tungstenite` (no TLS, no async runtime) and our own small
//! protocol layer rather than the Foxglove SDK crate, whose server brings tokio, a TLS stack and
//! its own global channel registry into the logger that runs on the table's small board; adsim
//! already has the channels, schemas and payloads (JSON, `adsim-io`'s `run::schema`), and needs
//! only to forward them. It is its own crate so that `adsim-io` (and the Python bindings) stay
//! free of networking: the seam is [`TapMessage`] (topic, log time, payload), the shape of the
//! live engine's message tap.
//!
//! **Never stalls the logger:** [`Publisher::publish`] is a `try_send` into a bounded queue;
//! every viewer has its own bounded queue, and what does not fit is dropped and counted
//! ([`Stats`]), never waited for. See [`server`] for the threads.

#![deny(missing_docs)]

pub mod client;
pub mod protocol;
pub mod server;

pub use protocol::ChannelSpec;
pub use server::{FoxgloveServer, Publisher, Resolver, ServerOptions, Stats, TapMessage};
