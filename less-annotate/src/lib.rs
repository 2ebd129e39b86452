//! The LESS annotation tool (beyond the paper, whose annotator is simulated from the ground truth; the rule it
//! applies is the paper's, Sec. 3.4 and supplement S.1): a local web server that shows a person one fused,
//! pre-segmented sub-sequence at a time, takes one click per class present in each component, and keeps the
//! clicks in a log that `labels = { clicks = "LABELS" }` trains on through the simulated campaign's own path.
//!
//! - [`session`]: the sequence, the log and the derived label files, without HTTP (tested on its own);
//! - [`server`]: the page and the API over a session;
//! - `page/`: the page (plain WebGL, no third-party script), embedded in the binary.
//!
//! [`bind`] takes the port before it opens anything, so a port in use is an error with nothing written; a
//! server bound beyond loopback requires a random token on every request.

pub mod browser;
pub mod server;
pub mod session;

use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

pub use session::{AnnotateError, Part, Session, SessionConfig};

/// Where to listen and what to serve.
#[derive(Clone, Debug)]
pub struct Options {
    pub session: SessionConfig,
    pub host: IpAddr,
    /// 0: any free port (tests).
    pub port: u16,
}

/// A bound server, not yet serving.
pub struct Server {
    listener: std::net::TcpListener,
    app: Arc<server::App>,
    /// The address to open, with the token when there is one.
    pub url: String,
    pub addr: SocketAddr,
    pub token: Option<String>,
    /// The log's torn last line, when one was dropped.
    pub warning: Option<String>,
}

/// A random token of 128 bits in hex, from the operating system's generator.
fn new_token() -> Result<String, AnnotateError> {
    use rand::TryRngCore as _;
    let mut bytes = [0u8; 16];
    rand::rngs::OsRng
        .try_fill_bytes(&mut bytes)
        .map_err(|e| AnnotateError::Refused(format!("no random token: {e}")))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Binds the port, then opens the session (campaign check, lock, log). Nothing is written when the port is
/// taken.
pub fn bind(opts: Options) -> Result<Server, AnnotateError> {
    let addr = SocketAddr::new(opts.host, opts.port);
    let listener =
        std::net::TcpListener::bind(addr).map_err(|source| AnnotateError::Bind { addr: addr.to_string(), source })?;
    listener.set_nonblocking(true).map_err(|source| AnnotateError::Bind { addr: addr.to_string(), source })?;
    let addr = listener.local_addr().map_err(|source| AnnotateError::Bind { addr: addr.to_string(), source })?;
    let token = if opts.host.is_loopback() { None } else { Some(new_token()?) };
    let session = Session::open(opts.session)?;
    let warning = session.warning.clone();
    let url = match &token {
        Some(t) => format!("http://{addr}/?token={t}"),
        None => format!("http://{addr}/"),
    };
    Ok(Server { listener, app: server::App::new(session, token.clone()), url, addr, token, warning })
}

/// A server running on its own thread.
pub struct Running {
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<Result<(), AnnotateError>>>,
}

impl Running {
    /// Stops serving and waits until the session (and its lock) is released.
    pub fn stop(mut self) -> Result<(), AnnotateError> {
        self.halt()
    }

    fn halt(&mut self) -> Result<(), AnnotateError> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| AnnotateError::Refused("the server thread panicked".into()))?,
            None => Ok(()),
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.halt();
    }
}

impl Server {
    /// Serves until the process ends (the log is synced click by click, so a kill loses nothing).
    pub fn run(self) -> Result<(), AnnotateError> {
        self.run_until(std::future::pending())
    }

    /// Serves on a thread of its own until [`Running::stop`].
    pub fn spawn(self) -> Running {
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            self.run_until(async move {
                let _ = rx.await;
            })
        });
        Running { stop: Some(tx), thread: Some(thread) }
    }

    fn run_until(self, stop: impl std::future::Future<Output = ()> + Send + 'static) -> Result<(), AnnotateError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| AnnotateError::Refused(format!("no async runtime: {e}")))?;
        let addr = self.addr;
        rt.block_on(async move {
            let listener = tokio::net::TcpListener::from_std(self.listener)
                .map_err(|source| AnnotateError::Bind { addr: addr.to_string(), source })?;
            // The first sub-sequence to show, prepared while the person opens the page.
            let first = self.app.resume_at();
            self.app.prefetch(first);
            axum::serve(listener, server::router(self.app))
                .with_graceful_shutdown(stop)
                .await
                .map_err(|source| AnnotateError::Bind { addr: addr.to_string(), source })
        })
    }
}
