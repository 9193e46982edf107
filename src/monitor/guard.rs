//! What keeps the monitor's clients from hurting the session (feature `monitor`): at most
//! [`ServeLimits::max_connections`] open at once (more are closed as they arrive, so idle
//! clients cannot use up the process's file descriptors, which the frame recorder needs),
//! and a connection on which the server has written nothing for
//! [`ServeLimits::idle_timeout`] is closed (a client that sends half a request, or
//! dribbles headers, is dropped; the event stream writes a keep-alive more often).

use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::{Instant, Sleep};

/// How many clients the monitor serves at once and how long one may sit idle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ServeLimits {
    pub max_connections: usize,
    pub idle_timeout: Duration,
}

impl Default for ServeLimits {
    fn default() -> Self {
        // A lab opens a page or two; the stream's keep-alive comes every 10 s.
        ServeLimits {
            max_connections: 64,
            idle_timeout: Duration::from_secs(20),
        }
    }
}

/// The listening socket with the limits applied to what it accepts.
pub struct GuardedListener {
    listener: TcpListener,
    permits: Arc<Semaphore>,
    limits: ServeLimits,
}

impl GuardedListener {
    pub fn new(listener: TcpListener, limits: ServeLimits) -> Self {
        GuardedListener {
            listener,
            permits: Arc::new(Semaphore::new(limits.max_connections)),
            limits,
        }
    }
}

impl axum::serve::Listener for GuardedListener {
    type Io = GuardedStream;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        loop {
            let (stream, addr) = match self.listener.accept().await {
                Ok(accepted) => accepted,
                Err(e) => {
                    // Out of descriptors or a reset before accept: wait, never spin.
                    tracing::debug!("monitor: accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            };
            match Arc::clone(&self.permits).try_acquire_owned() {
                Ok(permit) => {
                    return (
                        GuardedStream {
                            inner: stream,
                            idle: Box::pin(tokio::time::sleep(self.limits.idle_timeout)),
                            idle_timeout: self.limits.idle_timeout,
                            _permit: permit,
                        },
                        addr,
                    );
                }
                // Full: this one is closed at once (dropped).
                Err(_) => tracing::debug!(
                    "monitor: {addr} refused, {} clients open",
                    self.limits.max_connections
                ),
            }
        }
    }

    fn local_addr(&self) -> io::Result<Self::Addr> {
        self.listener.local_addr()
    }
}

/// A client connection that fails its reads once the server has written nothing for the
/// idle timeout, and frees its place when dropped.
pub struct GuardedStream {
    inner: TcpStream,
    idle: Pin<Box<Sleep>>,
    idle_timeout: Duration,
    _permit: OwnedSemaphorePermit,
}

impl AsyncRead for GuardedStream {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match Pin::new(&mut self.inner).poll_read(cx, buf) {
            Poll::Pending => match self.idle.as_mut().poll(cx) {
                Poll::Ready(()) => Poll::Ready(Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "the monitor's client sat idle",
                ))),
                Poll::Pending => Poll::Pending,
            },
            ready => ready,
        }
    }
}

impl AsyncWrite for GuardedStream {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        let written = Pin::new(&mut self.inner).poll_write(cx, buf);
        if let Poll::Ready(Ok(n)) = written
            && n > 0
        {
            let deadline = Instant::now() + self.idle_timeout;
            self.idle.as_mut().reset(deadline);
        }
        written
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}
