//! The part of the Foxglove WebSocket protocol v1 that a read-only data source speaks
//! (spec: `foxglove/ws-protocol`, `docs/spec.md`; the same messages under the subprotocol
//! names `foxglove.websocket.v1` and, since the Foxglove SDK took the protocol over,
//! `foxglove.sdk.v1`).
//!
//! Server → client: `serverInfo`, `advertise`, `unadvertise`, `status` (JSON text frames) and
//! message data (binary: opcode `0x01`, subscription id `u32` LE, log time `u64` LE ns, payload).
//! Client → server: `subscribe`, `unsubscribe`; anything else a client may send (publishing,
//! parameters, services) is answered with a `status` warning, since adsim offers none of it.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// The subprotocol names the server accepts, preferred first. The messages are the same.
pub const SUBPROTOCOLS: [&str; 2] = ["foxglove.sdk.v1", "foxglove.websocket.v1"];

/// Binary opcode of a server message-data frame.
pub const OP_MESSAGE_DATA: u8 = 0x01;

/// Length of a message-data frame's header: opcode, subscription id, log time.
pub const MESSAGE_DATA_HEADER_LEN: usize = 1 + 4 + 8;

/// `status` levels.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum StatusLevel {
    /// Information.
    Info = 0,
    /// Warning.
    Warning = 1,
    /// Error.
    Error = 2,
}

/// A channel as a data source offers it: topic, message encoding and schema.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelSpec {
    /// The topic (`/attitude/calibrated`).
    pub topic: String,
    /// The message encoding (`json`).
    pub encoding: String,
    /// The schema name (`adsim.Attitude`, `foxglove.LocationFix`); empty for none.
    pub schema_name: String,
    /// The schema encoding (`jsonschema`); empty for none.
    pub schema_encoding: String,
    /// The schema text (a JSON Schema for `jsonschema`); empty for none.
    pub schema: String,
}

impl ChannelSpec {
    /// A JSON channel with a JSON Schema.
    pub fn json(topic: &str, schema_name: &str, schema: &str) -> ChannelSpec {
        ChannelSpec {
            topic: topic.to_owned(),
            encoding: "json".to_owned(),
            schema_name: schema_name.to_owned(),
            schema_encoding: "jsonschema".to_owned(),
            schema: schema.to_owned(),
        }
    }

    /// A JSON channel without a schema (allowed for `json`: the viewer infers the fields).
    pub fn schemaless_json(topic: &str) -> ChannelSpec {
        ChannelSpec {
            topic: topic.to_owned(),
            encoding: "json".to_owned(),
            schema_name: String::new(),
            schema_encoding: String::new(),
            schema: String::new(),
        }
    }
}

/// `serverInfo`.
#[derive(Serialize, Debug)]
#[serde(tag = "op", rename = "serverInfo", rename_all = "camelCase")]
pub struct ServerInfo<'a> {
    /// Free-form name of the server.
    pub name: &'a str,
    /// Optional features: none (no client publishing, parameters, services or time).
    pub capabilities: Vec<&'a str>,
    /// Key-value information.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub metadata: BTreeMap<String, String>,
    /// Changes whenever the server restarts, so a viewer drops what it cached.
    pub session_id: String,
}

/// One channel of an `advertise`.
#[derive(Serialize, Debug)]
#[serde(rename_all = "camelCase")]
pub struct AdvertisedChannel<'a> {
    /// Channel id, unique for the server's life.
    pub id: u64,
    /// Topic.
    pub topic: &'a str,
    /// Message encoding.
    pub encoding: &'a str,
    /// Schema name.
    pub schema_name: &'a str,
    /// Schema encoding; left out when there is no schema.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schema_encoding: Option<&'a str>,
    /// Schema text (JSON Schema as is; binary schema encodings would be base64).
    pub schema: &'a str,
}

impl<'a> AdvertisedChannel<'a> {
    /// The advertisement of `spec` as channel `id`.
    pub fn new(id: u64, spec: &'a ChannelSpec) -> AdvertisedChannel<'a> {
        AdvertisedChannel {
            id,
            topic: &spec.topic,
            encoding: &spec.encoding,
            schema_name: &spec.schema_name,
            schema_encoding: (!spec.schema_encoding.is_empty())
                .then_some(spec.schema_encoding.as_str()),
            schema: &spec.schema,
        }
    }
}

/// `advertise`.
#[derive(Serialize, Debug)]
#[serde(tag = "op", rename = "advertise")]
pub struct Advertise<'a> {
    /// The channels.
    pub channels: Vec<AdvertisedChannel<'a>>,
}

/// `status`.
#[derive(Serialize, Debug)]
#[serde(tag = "op", rename = "status")]
pub struct Status<'a> {
    /// 0 info, 1 warning, 2 error.
    pub level: u8,
    /// The text.
    pub message: &'a str,
}

/// One subscription of a `subscribe`.
#[derive(Deserialize, Serialize, Copy, Clone, Debug, PartialEq, Eq)]
#[serde(rename_all = "camelCase")]
pub struct Subscription {
    /// The client's id for it (message-data frames carry it).
    pub id: u32,
    /// The advertised channel.
    pub channel_id: u64,
}

/// A message from a client, as far as the server understands it.
#[derive(Debug, PartialEq, Eq)]
pub enum ClientMessage {
    /// `subscribe`.
    Subscribe(Vec<Subscription>),
    /// `unsubscribe`.
    Unsubscribe(Vec<u32>),
    /// A valid message whose operation the server does not offer (`advertise`,
    /// `getParameters`, …): answered with a warning, never an error for the connection.
    Unsupported(String),
}

#[derive(Deserialize)]
struct Op {
    op: String,
}

#[derive(Deserialize)]
struct SubscribeMsg {
    subscriptions: Vec<Subscription>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct UnsubscribeMsg {
    subscription_ids: Vec<u32>,
}

/// Parses a client's text frame. `Err` says what is wrong, for a `status` error.
pub fn parse_client_text(text: &str) -> Result<ClientMessage, String> {
    let op: Op = serde_json::from_str(text).map_err(|e| format!("not a protocol message: {e}"))?;
    match op.op.as_str() {
        "subscribe" => serde_json::from_str::<SubscribeMsg>(text)
            .map(|m| ClientMessage::Subscribe(m.subscriptions))
            .map_err(|e| format!("subscribe: {e}")),
        "unsubscribe" => serde_json::from_str::<UnsubscribeMsg>(text)
            .map(|m| ClientMessage::Unsubscribe(m.subscription_ids))
            .map_err(|e| format!("unsubscribe: {e}")),
        other => Ok(ClientMessage::Unsupported(other.to_owned())),
    }
}

/// A message-data frame: opcode, subscription id, log time, payload.
pub fn message_data(subscription_id: u32, log_time_ns: u64, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(MESSAGE_DATA_HEADER_LEN + payload.len());
    out.push(OP_MESSAGE_DATA);
    out.extend_from_slice(&subscription_id.to_le_bytes());
    out.extend_from_slice(&log_time_ns.to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// The parts of a message-data frame (for clients and tests): subscription id, log time,
/// payload. `None` for another opcode or a frame too short.
pub fn parse_message_data(frame: &[u8]) -> Option<(u32, u64, &[u8])> {
    let (&op, rest) = frame.split_first()?;
    if op != OP_MESSAGE_DATA || rest.len() < MESSAGE_DATA_HEADER_LEN - 1 {
        return None;
    }
    let (sub, rest) = rest.split_at(4);
    let (time, payload) = rest.split_at(8);
    Some((
        u32::from_le_bytes(sub.try_into().ok()?),
        u64::from_le_bytes(time.try_into().ok()?),
        payload,
    ))
}

/// A JSON text of a server message (they serialise infallibly: strings and numbers only).
pub(crate) fn to_text<T: Serialize>(message: &T) -> String {
    serde_json::to_string(message).unwrap_or_else(|e| {
        // Unreachable for the types above; said as a protocol status rather than a panic.
        format!(r#"{{"op":"status","level":2,"message":"adsim: cannot encode a message: {e}"}}"#)
    })
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use serde_json::{Value, json};

    // The expected JSON is the Foxglove SDK's own snapshot of each message
    // (foxglove 0.30.3, rust/foxglove/src/protocol/**/snapshots), the outside reference.

    #[test]
    fn advertise_matches_the_sdk_snapshot() {
        let t1 = ChannelSpec::schemaless_json("/t1");
        let t2 = ChannelSpec::json("/t2", "t2-schema", r#"{"type": "object"}"#);
        let msg = Advertise {
            channels: vec![
                AdvertisedChannel::new(10, &t1),
                AdvertisedChannel::new(20, &t2),
            ],
        };
        let got: Value = serde_json::from_str(&to_text(&msg)).unwrap();
        let want = json!({
          "op": "advertise",
          "channels": [
            {"id": 10, "topic": "/t1", "encoding": "json", "schemaName": "", "schema": ""},
            {"id": 20, "topic": "/t2", "encoding": "json", "schemaName": "t2-schema",
             "schemaEncoding": "jsonschema", "schema": "{\"type\": \"object\"}"}
          ]
        });
        assert_eq!(got, want);
    }

    #[test]
    fn server_info_and_status_match_the_sdk_snapshots() {
        let info = ServerInfo {
            name: "example server",
            capabilities: vec![],
            metadata: BTreeMap::new(),
            session_id: "1675789422160".into(),
        };
        let got: Value = serde_json::from_str(&to_text(&info)).unwrap();
        assert_eq!(
            got,
            json!({"op": "serverInfo", "name": "example server", "capabilities": [],
                   "sessionId": "1675789422160"})
        );
        let status = Status {
            level: StatusLevel::Warning as u8,
            message: "Oh no",
        };
        let got: Value = serde_json::from_str(&to_text(&status)).unwrap();
        assert_eq!(got, json!({"op": "status", "level": 1, "message": "Oh no"}));
    }

    #[test]
    fn subscribe_and_unsubscribe_parse_the_sdk_snapshots() {
        let sub = r#"{"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 10},
                     {"id": 2, "channelId": 20}]}"#;
        assert_eq!(
            parse_client_text(sub).unwrap(),
            ClientMessage::Subscribe(vec![
                Subscription {
                    id: 1,
                    channel_id: 10
                },
                Subscription {
                    id: 2,
                    channel_id: 20
                }
            ])
        );
        let unsub = r#"{"op": "unsubscribe", "subscriptionIds": [1, 2, 3]}"#;
        assert_eq!(
            parse_client_text(unsub).unwrap(),
            ClientMessage::Unsubscribe(vec![1, 2, 3])
        );
        assert_eq!(
            parse_client_text(r#"{"op": "getParameters", "parameterNames": []}"#).unwrap(),
            ClientMessage::Unsupported("getParameters".into())
        );
        assert!(parse_client_text("[1,2]").is_err());
        assert!(parse_client_text(r#"{"op": "subscribe"}"#).is_err());
        assert!(
            parse_client_text(
                r#"{"op": "subscribe", "subscriptions": [{"id": -1, "channelId": 1}]}"#
            )
            .is_err()
        );
    }

    #[test]
    fn message_data_layout_is_the_spec_one() {
        // Spec: opcode 0x01, uint32 subscription id, uint64 receive timestamp (ns), payload; LE.
        let f = message_data(0x0102_0304, 0x1122_3344_5566_7788, b"{}");
        assert_eq!(
            f,
            [
                0x01, 0x04, 0x03, 0x02, 0x01, 0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11, b'{',
                b'}'
            ]
        );
        assert_eq!(
            parse_message_data(&f),
            Some((0x0102_0304, 0x1122_3344_5566_7788, &b"{}"[..]))
        );
        assert_eq!(parse_message_data(&f[..12]), None);
        assert_eq!(parse_message_data(&[0x02; 20]), None);
        assert_eq!(parse_message_data(&[]), None);
    }
}
