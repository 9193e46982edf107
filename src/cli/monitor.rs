//! `--monitor [ADDR]`, shared by `accom run` and `accom replay`: the address (loopback
//! unless one is given, with a warning for anything else), the live extraction's
//! options, and the server, which stops when the returned handle is dropped.

use std::net::SocketAddr;

use clap::Args;

use accom::extract::live::LiveOptions;
use accom::monitor::alerts::AlertRules;
use accom::monitor::live::Monitor;
use accom::session::live_feed::LiveMonitor;

use super::CliError;

/// When the monitor raises its frame-based alerts (docs/monitor.md).
#[derive(Debug, Args)]
pub(super) struct AlertArgs {
    /// Alert when no pupil is found for longer than this, s (default 1; 0.1–600).
    #[arg(long, value_name = "S", requires = "monitor", value_parser = alert_s)]
    alert_eye_lost_s: Option<f64>,
    /// Alert when the refraction stays outside the calibrated range for longer than this,
    /// s (default 0.5; 0.1–600).
    #[arg(long, value_name = "S", requires = "monitor", value_parser = alert_s)]
    alert_out_of_range_s: Option<f64>,
}

/// An alert's delay: within [`AlertRules::RANGE_S`].
fn alert_s(text: &str) -> Result<f64, String> {
    super::within(AlertRules::RANGE_S.0, AlertRules::RANGE_S.1)(text)
}

/// `--live-slowdown`: within [`LiveOptions::SLOWDOWN_RANGE`].
pub(super) fn slowdown(text: &str) -> Result<f64, String> {
    super::within(LiveOptions::SLOWDOWN_RANGE.0, LiveOptions::SLOWDOWN_RANGE.1)(text)
}

impl AlertArgs {
    fn rules(&self) -> AlertRules {
        let d = AlertRules::default();
        AlertRules {
            eye_lost_s: self.alert_eye_lost_s.unwrap_or(d.eye_lost_s),
            out_of_range_s: self.alert_out_of_range_s.unwrap_or(d.out_of_range_s),
        }
    }
}

/// The running page; dropping it stops the server.
pub(super) struct Served {
    #[cfg(feature = "monitor")]
    _server: accom::monitor::server::MonitorServer,
}

/// Parses `addr`, starts the server and says where it is.
pub(super) fn start(
    addr: &str,
    slowdown: Option<f64>,
    alerts: &AlertArgs,
) -> Result<(LiveMonitor, Served), CliError> {
    let addr: SocketAddr = addr.parse().map_err(|_| {
        CliError::bad_input(format!(
            "--monitor {addr:?}: give an address and port, e.g. 127.0.0.1:8750 (port 0 takes \
             any free port)"
        ))
    })?;
    if !addr.ip().is_loopback() {
        say!(
            "warning: the monitor listens on {addr}, reachable from other machines; it has no \
             password, and shows the subject's eye and the session's progress"
        );
    }
    let monitor = Monitor::new();
    let served = serve(&monitor, addr)?;
    let live = LiveMonitor {
        monitor,
        live: LiveOptions {
            slowdown: slowdown.unwrap_or(1.0),
            ..LiveOptions::default()
        },
        rules: alerts.rules(),
    };
    Ok((live, served))
}

#[cfg(feature = "monitor")]
fn serve(monitor: &Monitor, addr: SocketAddr) -> Result<Served, CliError> {
    let server = accom::monitor::server::serve(monitor.clone(), addr)
        .map_err(|e| CliError::failed(e.to_string()))?;
    // The line a script (and the tests) read the chosen port from.
    eprintln!("monitor: http://{}/", server.addr());
    Ok(Served { _server: server })
}

#[cfg(not(feature = "monitor"))]
fn serve(_monitor: &Monitor, _addr: SocketAddr) -> Result<Served, CliError> {
    Err(CliError::bad_input(
        "this accom was built without the `monitor` feature, so --monitor has no page to \
         serve; build with the default features",
    ))
}
