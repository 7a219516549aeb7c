//! Two network namespaces joined by a veth pair, for testing and measuring the network side on
//! one machine: namespace `a` has 127.100.<n>.1, `b` has 127.100.<n>.2 (loopback-range
//! addresses, routed over the veth with `net.ipv4.conf.all.route_localnet = 1` in each, so
//! nothing outside this machine is ever addressed). Needs root (CAP_NET_ADMIN); removed on drop.

use crate::NetError;
use std::process::Command;

/// The pair; both namespaces are deleted when it drops (which also deletes the veth).
#[derive(Debug)]
pub struct Pair {
    /// Namespace of the first end.
    pub a: String,
    /// Namespace of the second end.
    pub b: String,
    /// Address of `a`'s end.
    pub addr_a: String,
    /// Address of `b`'s end.
    pub addr_b: String,
}

fn ip(args: &[&str]) -> Result<(), NetError> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| NetError(format!("cannot run `ip` (iproute2): {e}")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(NetError(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        )))
    }
}

impl Pair {
    /// Creates `cascade-<tag>-a` and `-b`, the veth between them, and the addresses of subnet
    /// 127.100.`subnet`.0/24.
    pub fn create(tag: &str, subnet: u8) -> Result<Self, NetError> {
        let (a, b) = (format!("cascade-{tag}-a"), format!("cascade-{tag}-b"));
        // a namespace left by a killed run of the same tag goes first
        let _ = ip(&["netns", "del", &a]);
        let _ = ip(&["netns", "del", &b]);
        ip(&["netns", "add", &a])?;
        let pair = Pair {
            a: a.clone(),
            b: b.clone(),
            addr_a: format!("127.100.{subnet}.1"),
            addr_b: format!("127.100.{subnet}.2"),
        };
        ip(&["netns", "add", &b])?;
        // interface names are at most 15 bytes: short ones inside the namespaces
        let (va, vb) = (format!("cva{subnet}"), format!("cvb{subnet}"));
        ip(&[
            "link", "add", &va, "netns", &a, "type", "veth", "peer", "name", &vb, "netns", &b,
        ])?;
        for (ns, dev, addr) in [(&a, &va, &pair.addr_a), (&b, &vb, &pair.addr_b)] {
            let out = Command::new("ip")
                .args([
                    "netns",
                    "exec",
                    ns,
                    "sysctl",
                    "-qw",
                    "net.ipv4.conf.all.route_localnet=1",
                ])
                .output()
                .map_err(|e| NetError(format!("cannot run sysctl in {ns}: {e}")))?;
            if !out.status.success() {
                return Err(NetError(format!(
                    "route_localnet in {ns}: {}",
                    String::from_utf8_lossy(&out.stderr).trim()
                )));
            }
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
        }
        Ok(pair)
    }
}

impl Drop for Pair {
    fn drop(&mut self) {
        let _ = ip(&["netns", "del", &self.a]);
        let _ = ip(&["netns", "del", &self.b]);
    }
}
