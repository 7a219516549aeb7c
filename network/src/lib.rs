//! Beyond one machine, on Zenoh: the vehicle's telemetry out to ground stations and references
//! back in ([`bridge`]), any stage on another host ([`transport::Zenoh`], one more
//! [`runtime::transport::Transport`]), and a ground station that watches a fleet ([`ground`]).
//!
//! Security is part of the configuration, not an option left open ([`link`]): a plain `tcp/`
//! endpoint must be on a loopback address; anything that leaves the host is `tls/` with mutual
//! authentication against the configured certificate authority. Zenoh's multicast scouting is
//! off everywhere: a session talks to the endpoints it is given and to nobody else.
//!
//! What comes in from the network is untrusted: [`codec::decode`] checks the type name (the
//! Zenoh encoding) and the size before any byte becomes a sample, and the bridge checks every
//! reference against the flight envelope ([`bridge::Envelope`]) before it reaches the outer
//! loop; every refusal is counted by reason ([`codec::Refusal`]).

pub mod bridge;
pub mod codec;
pub mod ground;
pub mod link;
pub mod netns;
pub mod transport;

pub use link::{Link, Tls};
pub use transport::Zenoh;

/// A network-side error, phrased for the user.
#[derive(Debug)]
pub struct NetError(pub String);

impl std::fmt::Display for NetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NetError {}

impl From<NetError> for runtime::RuntimeError {
    fn from(e: NetError) -> Self {
        runtime::RuntimeError(e.0)
    }
}

/// Zenoh's error, with what we were doing.
pub(crate) fn zerr(what: &str, e: impl std::fmt::Display) -> NetError {
    NetError(format!("{what}: {e}"))
}
