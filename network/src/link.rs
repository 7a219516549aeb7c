//! Which endpoints a session listens on and connects to, and the rule that keeps a plain one on
//! loopback: `tcp/` only to a loopback address (127.0.0.0/8, ::1, `localhost`); to reach
//! another host the endpoint is `tls/`, and the session then authenticates both ends (mutual
//! TLS) against the configured certificate authority. The rule is checked before a session
//! opens, and the error names the field, the endpoint and what is allowed.

use crate::{NetError, zerr};
use std::net::IpAddr;
use std::path::PathBuf;

/// Mutual TLS: this end's certificate and key, and the authority both ends' certificates must
/// be signed by.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Tls {
    /// PEM certificate authority.
    pub root_ca: PathBuf,
    /// PEM certificate of this end.
    pub cert: PathBuf,
    /// PEM private key of this end.
    pub key: PathBuf,
}

/// The endpoints of one Zenoh session.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Link {
    /// Where it accepts sessions (`tcp/127.0.0.1:7447`, `tls/192.0.2.1:7447`).
    pub listen: Vec<String>,
    /// Where it connects to (retried in the background until the other end is there).
    pub connect: Vec<String>,
    /// Mutual TLS, required by any `tls/` endpoint.
    pub tls: Option<Tls>,
}

/// Peer, client or router: Zenoh's session modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Talks to the peers it connects to or that connect to it.
    Peer,
    /// Talks through the router it connects to.
    Client,
    /// Routes between its clients and peers.
    Router,
}

impl Mode {
    fn json(self) -> &'static str {
        match self {
            Mode::Peer => "\"peer\"",
            Mode::Client => "\"client\"",
            Mode::Router => "\"router\"",
        }
    }
}

/// True for a loopback host: 127.0.0.0/8, ::1 or `localhost`.
pub fn is_loopback(host: &str) -> bool {
    let h = host.trim_start_matches('[').trim_end_matches(']');
    h == "localhost" || h.parse::<IpAddr>().is_ok_and(|a| a.is_loopback())
}

/// Splits `proto/host:port` (a Zenoh locator, optionally with `#` or `?` options).
fn split(endpoint: &str) -> Option<(&str, &str)> {
    let (proto, rest) = endpoint.split_once('/')?;
    let addr = rest.split(['?', '#']).next()?;
    let (host, port) = addr.rsplit_once(':')?;
    port.parse::<u16>().ok()?;
    Some((proto, host))
}

impl Link {
    /// Checks every endpoint of `field` (`telemetry.zenoh`, `pipeline.zenoh`, …): a known
    /// protocol, plain TCP on loopback only, TLS only with certificates.
    pub fn check(&self, field: &str) -> Result<(), NetError> {
        for (what, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for e in list {
                let Some((proto, host)) = split(e) else {
                    return Err(NetError(format!(
                        "config field `{field}.{what}`: endpoint {e:?} is not `tcp/<host>:<port>` or `tls/<host>:<port>`"
                    )));
                };
                match proto {
                    "tcp" if is_loopback(host) => {}
                    "tcp" => {
                        return Err(NetError(format!(
                            "config field `{field}.{what}`: endpoint {e:?} is plain TCP to a non-loopback address; allowed: `tcp/` on 127.0.0.0/8, ::1 or localhost, or `tls/` with `{field}.tls` set"
                        )));
                    }
                    "tls" if self.tls.is_some() => {}
                    "tls" => {
                        return Err(NetError(format!(
                            "config field `{field}.{what}`: endpoint {e:?} is TLS but `{field}.tls` (root_ca, cert, key) is not set"
                        )));
                    }
                    other => {
                        return Err(NetError(format!(
                            "config field `{field}.{what}`: endpoint {e:?} uses {other:?}; allowed: tcp (loopback only), tls"
                        )));
                    }
                }
            }
        }
        if let Some(t) = &self.tls {
            for (name, p) in [("root_ca", &t.root_ca), ("cert", &t.cert), ("key", &t.key)] {
                if !p.is_file() {
                    return Err(NetError(format!(
                        "config field `{field}.tls.{name}`: {} is not a readable file",
                        p.display()
                    )));
                }
            }
        }
        Ok(())
    }

    /// The Zenoh configuration of a session in `mode` on these endpoints (checked first).
    pub fn zenoh_config(&self, field: &str, mode: Mode) -> Result<zenoh::Config, NetError> {
        self.check(field)?;
        let mut c = zenoh::Config::default();
        let list = json_list;
        let mut set = |key: &str, value: &str| {
            c.insert_json5(key, value)
                .map_err(|e| zerr(&format!("Zenoh config {key} = {value}"), e))
        };
        set("mode", mode.json())?;
        // never announce or look for anybody: only the endpoints given here
        set("scouting/multicast/enabled", "false")?;
        set("listen/endpoints", &list(&self.listen))?;
        set("connect/endpoints", &list(&self.connect))?;
        if mode == Mode::Client {
            // a stage's router (the supervisor) is up before the stage starts: connect, or fail
            set("connect/timeout_ms", "10000")?;
            set("connect/exit_on_failure", "true")?;
        } else {
            // an end that is not there yet is retried in the background (-1: for ever): a
            // vehicle flies whether or not its ground station is up
            set("connect/timeout_ms", "-1")?;
            set("connect/exit_on_failure", "false")?;
        }
        set(
            "connect/retry",
            "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}",
        )?;
        // no administration space, no plugins: nothing answers that was not asked for
        set("adminspace/enabled", "false")?;
        set("plugins_loading/enabled", "false")?;
        if let Some(t) = &self.tls {
            let path = |p: &PathBuf| format!("{:?}", p.display().to_string());
            set("transport/link/tls/root_ca_certificate", &path(&t.root_ca))?;
            set("transport/link/tls/listen_certificate", &path(&t.cert))?;
            set("transport/link/tls/listen_private_key", &path(&t.key))?;
            set("transport/link/tls/connect_certificate", &path(&t.cert))?;
            set("transport/link/tls/connect_private_key", &path(&t.key))?;
            // both ends show a certificate of the authority
            set("transport/link/tls/enable_mtls", "true")?;
        }
        Ok(c)
    }

    /// Opens a session in `mode` on these endpoints.
    pub fn open(&self, field: &str, mode: Mode) -> Result<zenoh::Session, NetError> {
        use zenoh::Wait;
        let c = self.zenoh_config(field, mode)?;
        zenoh::open(c)
            .wait()
            .map_err(|e| zerr(&format!("cannot open the Zenoh session of `{field}`"), e))
    }
}

/// `["a", "b"]`.
fn json_list(l: &[String]) -> String {
    let items: Vec<String> = l.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", items.join(","))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link(listen: &[&str], tls: bool) -> Link {
        Link {
            listen: listen.iter().map(|s| s.to_string()).collect(),
            connect: vec![],
            tls: tls.then(|| Tls {
                root_ca: "/nonexistent/ca.pem".into(),
                cert: "/nonexistent/c.pem".into(),
                key: "/nonexistent/k.pem".into(),
            }),
        }
    }

    #[test]
    fn plain_tcp_is_loopback_only() {
        for ok in [
            "tcp/127.0.0.1:7447",
            "tcp/127.100.0.2:0",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
        ] {
            link(&[ok], false).check("t").unwrap();
        }
        for bad in ["tcp/0.0.0.0:7447", "tcp/192.0.2.1:7447", "tcp/[::]:7447"] {
            let e = link(&[bad], false).check("telemetry.zenoh").unwrap_err().0;
            assert!(
                e.contains("telemetry.zenoh.listen") && e.contains(bad),
                "{e}"
            );
            assert!(e.contains("loopback"), "{e}");
        }
    }

    #[test]
    fn tls_needs_certificates_and_other_protocols_are_refused() {
        let e = link(&["tls/192.0.2.1:7447"], false)
            .check("f")
            .unwrap_err()
            .0;
        assert!(e.contains("`f.tls`"), "{e}");
        // with a TLS section the endpoint passes, but the files must exist
        let e = link(&["tls/192.0.2.1:7447"], true)
            .check("f")
            .unwrap_err()
            .0;
        assert!(
            e.contains("f.tls.root_ca") && e.contains("/nonexistent/ca.pem"),
            "{e}"
        );
        let e = link(&["udp/127.0.0.1:7447"], false)
            .check("f")
            .unwrap_err()
            .0;
        assert!(e.contains("\"udp\""), "{e}");
        let e = link(&["127.0.0.1:7447"], false).check("f").unwrap_err().0;
        assert!(e.contains("is not `tcp/"), "{e}");
    }
}
