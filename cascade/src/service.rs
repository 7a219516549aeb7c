//! `cascade install-service`: a systemd unit that flies a config at boot and flies it again
//! when a flight fails, with the rights a real-time flight needs (`cascade doctor` checks
//! them) and its output to the journal. Pure text here; the CLI writes the file.
//!
//! Exit statuses ([`supervisor::fly::Ending`]): 0 the flight flew to its end (or was stopped,
//! when it flies until stopped), 3 stopped early by SIGINT/SIGTERM, 4 the plant flew its
//! failsafe, 5 a stage failed, 2 anything else (a config refused, a machine that cannot start
//! a flight). The unit restarts the flight on 4, 5 and on a crash; not on 2 (restarting does
//! not mend a config), nor on 3 (somebody stopped it: `systemctl stop` is SIGTERM).

use std::path::{Path, PathBuf};

/// What the unit flies, and how.
#[derive(Clone, Debug, PartialEq)]
pub struct Service {
    /// The `cascade` binary (absolute).
    pub exe: PathBuf,
    /// The flight config (absolute).
    pub config: PathBuf,
    /// The output folder (absolute).
    pub out: PathBuf,
    /// The working directory (absolute): the config's relative paths resolve from its own
    /// folder, the rest from here.
    pub workdir: PathBuf,
    /// The CPUs the flight may run on (its stages pin themselves within them), e.g. "0-3".
    pub cpus: String,
    /// The user it runs as (None: root).
    pub user: Option<String>,
    /// Seconds between a failed flight and the next.
    pub restart_s: u32,
}

/// SCHED_FIFO priorities the stages take (runtime's placement) stay below this.
pub const RTPRIO: u32 = 98;
/// Flights restarted at most this many times in [`START_LIMIT_S`] before systemd gives up.
pub const START_LIMIT: u32 = 5;
/// See [`START_LIMIT`].
pub const START_LIMIT_S: u32 = 300;

/// Quotes a path for a unit file's command line: in double quotes, `\` and `"` escaped, `%`
/// doubled (systemd's specifier character). (WorkingDirectory= takes its path unquoted.)
fn quoted(p: &Path) -> String {
    let s = p.display().to_string();
    format!(
        "\"{}\"",
        s.replace('\\', "\\\\")
            .replace('"', "\\\"")
            .replace('%', "%%")
    )
}

impl Service {
    /// The unit file's text.
    pub fn unit(&self) -> String {
        let user = self
            .user
            .as_ref()
            .map_or(String::new(), |u| format!("User={u}\n"));
        format!(
            "# Written by `cascade install-service` (docs/deploy.md).
[Unit]
Description=cascade flight of {config}
Documentation=file://{doc}
After=local-fs.target
StartLimitIntervalSec={START_LIMIT_S}
StartLimitBurst={START_LIMIT}

[Service]
Type=exec
{user}WorkingDirectory={workdir}
ExecStart={exe} fly --config {qconfig} --out {out}
# what real-time flight needs (`cascade doctor`): SCHED_FIFO, locked memory, its CPUs
LimitRTPRIO={RTPRIO}
LimitMEMLOCK=infinity
CPUAffinity={cpus}
# 0: flown to its end; 3: stopped by a signal (SIGTERM is how systemd stops it)
SuccessExitStatus=3
# a failsafe (4), a failed stage (5) or a crash flies again; a config error (2) does not
Restart=on-failure
RestartPreventExitStatus=2
RestartSec={restart}
# the stages stop within their grace on SIGTERM; the supervisor kills what remains
TimeoutStopSec=30
KillMode=mixed
StandardOutput=journal
StandardError=journal
SyslogIdentifier=cascade

[Install]
WantedBy=multi-user.target
",
            config = self.config.display(),
            doc = self.workdir.join("docs/deploy.md").display(),
            workdir = self.workdir.display().to_string().replace('%', "%%"),
            exe = quoted(&self.exe),
            qconfig = quoted(&self.config),
            out = quoted(&self.out),
            cpus = self.cpus,
            restart = self.restart_s,
        )
    }
}

/// The CPUs online on this machine, as systemd's CPUAffinity reads them ("0-N").
pub fn online_cpus() -> String {
    std::fs::read_to_string("/sys/devices/system/cpu/online")
        .map(|s| s.trim().replace(',', " "))
        .unwrap_or_else(|_| "0".into())
}
