//! The monitor's web server (feature `monitor`): the page at `/`, the state as JSON at
//! `/api/state`, server-sent events at `/api/stream`, and the latest frame with its fit
//! drawn at `/frame.png`. One thread runs a current-thread tokio runtime; nothing it does
//! can hold up capture or presentation, which only ever take the monitor's lock for the
//! time of a copy.
//!
//! The page (`page.html`) is one file with its script and style inline: it fetches nothing
//! from elsewhere, so it works on a rig with no network.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;

use super::guard::{GuardedListener, ServeLimits};
use super::live::Monitor;

/// How often a stream looks for new events, and how long it stays silent before a
/// keep-alive comment (proxies and browsers drop idle connections).
const POLL: Duration = Duration::from_millis(20);
const KEEP_ALIVE: Duration = Duration::from_secs(10);
/// Most events one write carries (a page that reconnects catches up in chunks).
const BATCH: usize = 512;

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(
        "the monitor cannot listen on {addr}: {source}; give another address with \
         --monitor ADDR (port 0 takes any free port)"
    )]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("the monitor's server could not start: {0}")]
    Runtime(std::io::Error),
}

#[derive(Clone)]
struct App {
    monitor: Monitor,
    stopping: Arc<AtomicBool>,
}

/// The running server; dropping it stops it.
pub struct MonitorServer {
    addr: SocketAddr,
    stopping: Arc<AtomicBool>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl MonitorServer {
    /// The address it listens on (the port chosen, for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for MonitorServer {
    fn drop(&mut self) {
        self.stopping.store(true, Ordering::SeqCst);
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// How long the server waits, once the session ends, for clients still being answered.
const SHUTDOWN_GRACE: Duration = Duration::from_secs(2);

/// Serves `monitor` on `addr` until the returned server is dropped, with the default
/// limits on its clients.
pub fn serve(monitor: Monitor, addr: SocketAddr) -> Result<MonitorServer, ServeError> {
    serve_with(monitor, addr, ServeLimits::default())
}

/// Serves `monitor` on `addr` with `limits` on its clients until the returned server is
/// dropped; dropping it waits at most [`SHUTDOWN_GRACE`] for clients still connected.
fn serve_with(
    monitor: Monitor,
    addr: SocketAddr,
    limits: ServeLimits,
) -> Result<MonitorServer, ServeError> {
    let listener =
        std::net::TcpListener::bind(addr).map_err(|source| ServeError::Bind { addr, source })?;
    let bound = listener
        .local_addr()
        .map_err(|source| ServeError::Bind { addr, source })?;
    listener
        .set_nonblocking(true)
        .map_err(|source| ServeError::Bind { addr, source })?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(ServeError::Runtime)?;
    let stopping = Arc::new(AtomicBool::new(false));
    let app = App {
        monitor,
        stopping: stopping.clone(),
    };
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let thread = std::thread::Builder::new()
        .name("monitor server".into())
        .spawn(move || {
            runtime.block_on(async move {
                let Ok(listener) = tokio::net::TcpListener::from_std(listener) else {
                    tracing::warn!("monitor: the server could not take its socket");
                    return;
                };
                let router = Router::new()
                    .route("/", get(page))
                    .route("/api/state", get(state))
                    .route("/api/stream", get(stream))
                    .route("/frame.png", get(frame))
                    .with_state(app)
                    .layer(axum::middleware::from_fn(
                        move |request: axum::extract::Request, next: axum::middleware::Next| {
                            host_guard(bound, request, next)
                        },
                    ));
                let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
                let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
                    let _ = rx.wait_for(|s| *s).await;
                };
                let served = axum::serve(GuardedListener::new(listener, limits), router)
                    .with_graceful_shutdown(stopped(stop_rx.clone()))
                    .into_future();
                // The end of the session starts a graceful shutdown; a client that keeps
                // its connection open does not keep the process alive past the grace.
                let signal = async move {
                    let _ = rx.await;
                    let _ = stop_tx.send(true);
                    tokio::time::sleep(SHUTDOWN_GRACE).await;
                };
                futures_util::pin_mut!(served);
                futures_util::pin_mut!(signal);
                if let futures_util::future::Either::Left((Err(e), _)) =
                    futures_util::future::select(served, signal).await
                {
                    tracing::warn!("monitor: the server stopped: {e}");
                }
            });
        })
        .map_err(ServeError::Runtime)?;
    Ok(MonitorServer {
        addr: bound,
        stopping,
        shutdown: Some(tx),
        thread: Some(thread),
    })
}

/// On a loopback address, a request must name this server in its `Host` header
/// (`localhost`, a loopback address, the bound port): a page from elsewhere whose name
/// was re-pointed at 127.0.0.1 (DNS rebinding) sends its own name and is refused. A bind to
/// another address was asked for by the user and serves any name.
fn host_allowed(host: Option<&str>, bound: SocketAddr) -> bool {
    if !bound.ip().is_loopback() {
        return true;
    }
    // HTTP/1.0 clients may send none; a browser always does.
    let Some(host) = host else {
        return true;
    };
    let (name, port) = match host.rsplit_once(':') {
        // `[::1]:8750`, `localhost:8750`, `127.0.0.1:8750`.
        Some((name, port)) if !name.is_empty() && !port.contains(']') => (name, Some(port)),
        _ => (host, None),
    };
    if port.is_some_and(|p| p.parse::<u16>() != Ok(bound.port())) {
        return false;
    }
    let name = name.trim_start_matches('[').trim_end_matches(']');
    name.eq_ignore_ascii_case("localhost")
        || name
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

async fn host_guard(
    bound: SocketAddr,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let host = request
        .headers()
        .get(header::HOST)
        .map(|v| v.to_str().unwrap_or("\u{fffd}"));
    if host_allowed(host, bound) {
        return next.run(request).await;
    }
    (
        StatusCode::FORBIDDEN,
        format!(
            "this monitor answers only requests addressed to it: open http://127.0.0.1:{}/",
            bound.port()
        ),
    )
        .into_response()
}

async fn page() -> Html<&'static str> {
    Html(include_str!("page.html"))
}

/// Responses the page polls are never cached.
fn uncached(content_type: &'static str, body: impl Into<Body>) -> Response {
    let mut response = Response::new(body.into());
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    response
}

async fn state(State(app): State<App>) -> Response {
    uncached("application/json", app.monitor.state_json().to_string())
}

async fn frame(State(app): State<App>) -> Response {
    match app.monitor.frame_png() {
        Some(png) => uncached("image/png", png),
        None => (StatusCode::NOT_FOUND, "no frame measured yet").into_response(),
    }
}

/// Where one stream is.
struct Reader {
    app: App,
    cursor: u64,
    /// The first write tells the browser how soon to reconnect.
    started: bool,
    last_write: Instant,
}

async fn stream(State(app): State<App>, headers: HeaderMap) -> Response {
    let last = headers
        .get("last-event-id")
        .and_then(|v| v.to_str().ok())
        .map(str::to_string);
    let cursor = app.monitor.cursor_after(last.as_deref());
    let reader = Reader {
        app,
        cursor,
        started: false,
        last_write: Instant::now(),
    };
    let events = futures_util::stream::unfold(reader, |mut r| async move {
        loop {
            // A stopping server still sends what is left (the session's last events).
            let stopping = r.app.stopping.load(Ordering::SeqCst);
            let batch = r.app.monitor.events_after(r.cursor, BATCH);
            if stopping && batch.events.is_empty() {
                return None;
            }
            let mut text = String::new();
            if !r.started {
                r.started = true;
                text.push_str("retry: 1000\n\n");
            }
            if batch.missed > 0 {
                text.push_str(&format!(
                    "event: missed\ndata: {{\"events\":{}}}\n\n",
                    batch.missed
                ));
            }
            for e in &batch.events {
                text.push_str(&e.text);
            }
            r.cursor = batch.next;
            if text.is_empty() && r.last_write.elapsed() >= KEEP_ALIVE {
                text.push_str(": keep-alive\n\n");
            }
            if !text.is_empty() {
                r.last_write = Instant::now();
                return Some((Ok::<_, std::convert::Infallible>(Bytes::from(text)), r));
            }
            tokio::time::sleep(POLL).await;
        }
    });
    uncached("text/event-stream", Body::from_stream(events))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loopback_monitor_answers_only_requests_that_name_it() {
        let bound: SocketAddr = "127.0.0.1:8750".parse().unwrap();
        for host in [
            "127.0.0.1:8750",
            "localhost:8750",
            "LOCALHOST",
            "[::1]:8750",
            "127.0.0.2:8750",
        ] {
            assert!(host_allowed(Some(host), bound), "{host}");
        }
        assert!(host_allowed(None, bound));
        for host in [
            "evil.example:8750",
            "evil.example",
            "127.0.0.1:8751",
            "localhost.evil.example:8750",
            "10.0.0.1:8750",
            "127.0.0.1:x",
            "",
            "\u{fffd}",
        ] {
            assert!(!host_allowed(Some(host), bound), "{host}");
        }
        let v6: SocketAddr = "[::1]:9000".parse().unwrap();
        assert!(host_allowed(Some("[::1]:9000"), v6));
        assert!(!host_allowed(Some("[::1]:8750"), v6));
        // A bind to every address was asked for: any name.
        let open: SocketAddr = "0.0.0.0:8750".parse().unwrap();
        assert!(host_allowed(Some("rig-pc.lab:8750"), open));
    }
}
