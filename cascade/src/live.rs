//! The live view: a Foxglove WebSocket server (the `foxglove` crate's) in the logger process,
//! streaming what the recorder records — the same topics, schemas and bytes — while flying.
//! It is fed by the logger's polled reads, so it adds no wake-up to a control stage; it
//! listens on loopback only (no TLS, no access control: tunnel it, e.g. over SSH, to watch
//! from another machine).

use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use std::sync::Arc;

/// The server and one channel per recorded topic.
pub struct Live {
    server: foxglove::WebSocketServerHandle,
    channels: Vec<Arc<RawChannel>>,
}

impl Live {
    /// Starts the server on 127.0.0.1:`port` (0: any free port).
    pub fn start(port: u16) -> Result<Self, String> {
        let server = WebSocketServer::new()
            .name("cascade")
            .bind("127.0.0.1", port)
            .start_blocking()
            .map_err(|e| {
                format!("cannot start the Foxglove live server on 127.0.0.1:{port}: {e}")
            })?;
        let channels = recorder::TOPICS
            .iter()
            .map(|t| {
                let schema = t.schema();
                ChannelBuilder::new(t.topic())
                    .message_encoding(t.encoding)
                    .schema(Schema::new(schema.0, schema.1, schema.2.into_bytes()))
                    .build_raw()
                    .map_err(|e| format!("live channel {}: {e}", t.topic()))
            })
            .collect::<Result<_, _>>()?;
        Ok(Live { server, channels })
    }

    /// The port it listens on.
    pub fn port(&self) -> u16 {
        self.server.port()
    }

    /// Sends message `data` of topic `topic` (an index of `recorder::TOPICS`), at flight time `t_ns`.
    pub fn send(&self, topic: usize, t_ns: u64, data: &[u8]) {
        let c = &self.channels[topic];
        // only when a client subscribed: no copy otherwise
        if c.has_sinks() {
            c.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(t_ns),
                },
            );
        }
    }
}
