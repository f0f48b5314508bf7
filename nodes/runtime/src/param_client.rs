//! The asking side of live parameters: a ParamChange to one node, answered by its ParamAck.
//! `cardiotwin param set` and the live view's parameter panel both go through here, so every
//! change takes the same validated path (the node's own ParamStore decides).

use std::time::{Duration, Instant};

use cardiotwin_msgs::{Header, ParamAck, ParamChange};

use crate::bus::{Bus, BusError, Publisher, Subscriber, wall_time_ns};

/// Sends parameter changes and waits for their acknowledgements.
pub struct ParamClient {
    changes: Publisher<ParamChange>,
    acks: Subscriber<ParamAck>,
    requests: u64,
}

impl std::fmt::Debug for ParamClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParamClient")
            .field("requests", &self.requests)
            .finish()
    }
}

impl ParamClient {
    pub fn new(bus: &Bus) -> Result<Self, BusError> {
        Ok(Self {
            changes: bus.publisher()?,
            acks: bus.subscriber()?,
            requests: 0,
        })
    }

    /// Asks `target` to set `name` to `value`; the node's answer, or `None` when no node of
    /// that name answered within `timeout`.
    ///
    /// The change is resent every half second until answered: the change topic is not
    /// latched, and a node that joins a moment later must still get it. Nodes apply a request
    /// id once, so a resend never applies twice.
    pub fn set(
        &mut self,
        target: &str,
        name: &str,
        value: &serde_json::Value,
        timeout: Duration,
    ) -> Result<Option<ParamAck>, BusError> {
        self.requests += 1;
        // Unique across processes and calls: wall time, this process, this client's count.
        let request_id = (wall_time_ns() as u64)
            ^ (u64::from(std::process::id()) << 40)
            ^ self.requests.rotate_right(8);
        let mut change = ParamChange {
            header: Header::default(),
            target_node: target.to_string(),
            name: name.to_string(),
            value_json: value.to_string(),
            request_id,
        };
        let deadline = Instant::now() + timeout;
        let mut next_send = Instant::now();
        while Instant::now() < deadline {
            if Instant::now() >= next_send {
                self.changes.publish(&mut change)?;
                next_send = Instant::now() + Duration::from_millis(500);
            }
            if let Some(ack) = self.acks.recv(Duration::from_millis(50))?
                && ack.request_id == request_id
            {
                return Ok(Some(ack));
            }
        }
        Ok(None)
    }
}
