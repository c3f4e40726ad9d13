//! [`Viewer`]: a minimal Foxglove WebSocket client, as the Foxglove app connects: for the
//! end-to-end tests of the server and for tools that check a running logger from a script.

use std::net::{TcpStream, ToSocketAddrs};
use std::time::Duration;

use serde::Deserialize;
use tungstenite::client::IntoClientRequest;
use tungstenite::http::{HeaderValue, header::SEC_WEBSOCKET_PROTOCOL};
use tungstenite::{Message, WebSocket};

use crate::protocol::{Subscription, parse_message_data};

/// A channel as a server advertised it.
#[derive(Deserialize, Clone, Debug, PartialEq, Eq)]
#[serde(rename_all = "camelCase")]
pub struct Advertised {
    /// Channel id.
    pub id: u64,
    /// Topic.
    pub topic: String,
    /// Message encoding.
    pub encoding: String,
    /// Schema name.
    pub schema_name: String,
    /// Schema encoding, if any.
    #[serde(default)]
    pub schema_encoding: Option<String>,
    /// Schema text.
    pub schema: String,
}

/// What a server sent.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    /// `serverInfo`, as sent.
    ServerInfo(serde_json::Value),
    /// `advertise`.
    Advertise(Vec<Advertised>),
    /// `unadvertise`.
    Unadvertise(Vec<u64>),
    /// `status`: level and message.
    Status(u8, String),
    /// Any other JSON message, as sent.
    OtherText(serde_json::Value),
    /// A message-data frame.
    Data {
        /// The subscription it belongs to.
        subscription_id: u32,
        /// Its log time, ns.
        log_time_ns: u64,
        /// Its payload.
        payload: Vec<u8>,
    },
    /// The server closed the connection.
    Closed,
}

/// A connected viewer.
pub struct Viewer {
    ws: WebSocket<TcpStream>,
    /// The subprotocol the server chose.
    pub subprotocol: String,
}

#[derive(Deserialize)]
struct AdvertiseMsg {
    channels: Vec<Advertised>,
}

#[derive(Deserialize)]
#[serde(rename_all = "camelCase")]
struct UnadvertiseMsg {
    channel_ids: Vec<u64>,
}

#[derive(Deserialize)]
struct StatusMsg {
    level: u8,
    message: String,
}

impl Viewer {
    /// Connects to `addr` offering `subprotocol`; reads wait at most `read_timeout`.
    pub fn connect(
        addr: impl ToSocketAddrs,
        subprotocol: &str,
        read_timeout: Duration,
    ) -> Result<Viewer, String> {
        let stream = TcpStream::connect(addr).map_err(|e| format!("connect: {e}"))?;
        let peer = stream.peer_addr().map_err(|e| e.to_string())?;
        stream
            .set_read_timeout(Some(read_timeout))
            .map_err(|e| e.to_string())?;
        let mut request = format!("ws://{peer}/")
            .into_client_request()
            .map_err(|e| e.to_string())?;
        request.headers_mut().insert(
            SEC_WEBSOCKET_PROTOCOL,
            HeaderValue::from_str(subprotocol).map_err(|e| e.to_string())?,
        );
        let (ws, response) =
            tungstenite::client(request, stream).map_err(|e| format!("handshake: {e}"))?;
        let subprotocol = response
            .headers()
            .get(SEC_WEBSOCKET_PROTOCOL)
            .and_then(|v| v.to_str().ok())
            .unwrap_or_default()
            .to_owned();
        Ok(Viewer { ws, subprotocol })
    }

    /// The next thing the server sent (waits up to the read timeout: `Err` then).
    pub fn next_event(&mut self) -> Result<Event, String> {
        loop {
            let m = match self.ws.read() {
                Ok(m) => m,
                Err(tungstenite::Error::ConnectionClosed) => return Ok(Event::Closed),
                Err(e) => return Err(e.to_string()),
            };
            match m {
                Message::Text(t) => return parse_text(t.as_str()),
                Message::Binary(b) => {
                    let (subscription_id, log_time_ns, payload) = parse_message_data(&b)
                        .ok_or_else(|| format!("not a message-data frame: {} bytes", b.len()))?;
                    return Ok(Event::Data {
                        subscription_id,
                        log_time_ns,
                        payload: payload.to_vec(),
                    });
                }
                Message::Close(_) => return Ok(Event::Closed),
                _ => {}
            }
        }
    }

    /// Subscribes: (subscription id, channel id) pairs.
    pub fn subscribe(&mut self, subs: &[(u32, u64)]) -> Result<(), String> {
        let subs: Vec<Subscription> = subs
            .iter()
            .map(|&(id, channel_id)| Subscription { id, channel_id })
            .collect();
        let text = serde_json::json!({"op": "subscribe", "subscriptions": subs}).to_string();
        self.send_text(&text)
    }

    /// Unsubscribes.
    pub fn unsubscribe(&mut self, ids: &[u32]) -> Result<(), String> {
        let text = serde_json::json!({"op": "unsubscribe", "subscriptionIds": ids}).to_string();
        self.send_text(&text)
    }

    /// Sends a text frame as is.
    pub fn send_text(&mut self, text: &str) -> Result<(), String> {
        self.ws
            .send(Message::text(text.to_owned()))
            .map_err(|e| e.to_string())
    }

    /// Closes the connection politely.
    pub fn close(mut self) {
        let _ = self.ws.close(None);
        let _ = self.ws.flush();
    }

    /// The socket, e.g. to cut it without a close (a viewer that vanishes).
    pub fn into_stream(self) -> TcpStream {
        self.ws.into_inner()
    }
}

fn parse_text(text: &str) -> Result<Event, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("JSON: {e}"))?;
    let op = v
        .get("op")
        .and_then(|o| o.as_str())
        .unwrap_or_default()
        .to_owned();
    let bad = |e: serde_json::Error| format!("{op}: {e}");
    Ok(match op.as_str() {
        "serverInfo" => Event::ServerInfo(v),
        "advertise" => Event::Advertise(
            serde_json::from_value::<AdvertiseMsg>(v)
                .map_err(bad)?
                .channels,
        ),
        "unadvertise" => Event::Unadvertise(
            serde_json::from_value::<UnadvertiseMsg>(v)
                .map_err(bad)?
                .channel_ids,
        ),
        "status" => {
            let s: StatusMsg = serde_json::from_value(v).map_err(bad)?;
            Event::Status(s.level, s.message)
        }
        _ => Event::OtherText(v),
    })
}
