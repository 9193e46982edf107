//! `--monitor [ADDR]`, shared by `accom run` and `accom replay`: the address (loopback
//! unless one is given, with a warning for anything else), the live extraction's
//! options, and the server, which stops when the returned handle is dropped.

use std::net::SocketAddr;

use accom::extract::live::LiveOptions;
use accom::monitor::alerts::AlertRules;
use accom::monitor::live::Monitor;
use accom::session::live_feed::LiveMonitor;

use super::CliError;

/// The running page; dropping it stops the server.
pub struct Served {
    #[cfg(feature = "monitor")]
    _server: accom::monitor::server::MonitorServer,
}

/// Parses `addr`, starts the server and says where it is.
pub fn start(addr: &str, slowdown: Option<f64>) -> Result<(LiveMonitor, Served), CliError> {
    let addr: SocketAddr = addr.parse().map_err(|_| {
        CliError::bad_input(format!(
            "--monitor {addr:?}: give an address and port, e.g. 127.0.0.1:8750 (port 0 takes \
             any free port)"
        ))
    })?;
    if !addr.ip().is_loopback() {
        eprintln!(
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
        rules: AlertRules::default(),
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
