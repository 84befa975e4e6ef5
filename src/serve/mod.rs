//! `kpde serve`: the playground, a page in the browser that edits, runs and animates a problem
//! as it solves (cargo feature `serve`, on by default).
//!
//! The server is axum on tokio. Solves run on their own threads through the one run path
//! ([`crate::run::Run::execute`]) with a [`Progress`](crate::run::Progress) reporter that
//! turns the run's steps, warnings and frames into server-sent events; there is no second
//! time loop. The API (fixed names, for scripts and tests):
//!
//! | request | answer |
//! |---|---|
//! | `GET /api/problems` | `[{name, title, dim}]` of the served files |
//! | `GET /api/problems/{name}` | the file's text |
//! | `POST /api/check {problem, settings, name?}` | `kpde check`'s report as JSON |
//! | `POST /api/runs {problem, settings, name?}` | 201 `{id}` |
//! | `GET /api/runs/{id}/events` | `text/event-stream`: `frame`, `warning`, `progress`, then one of `done`, `failed`, `cancelled` |
//! | `POST /api/runs/{id}/pause`, `…/resume` | the run waits at the end of a step, or goes on |
//! | `DELETE /api/runs/{id}` | cancels at the end of the current step |
//!
//! Bad input is answered 400 `{error, key}` with the command line's message for the same
//! input; more solves than `--max-runs` at once, 429; a body over 1 MiB, 413. The page itself
//! and its plotting library are compiled into the binary (from `web/`): it works offline.

mod api;
mod assets;
pub mod frames;
mod gallery;
mod request;
mod runs;

pub use gallery::{Gallery, GalleryError};
pub use request::{RunRequest, ViewSettings};

use crate::calibrate::Calibration;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

/// Largest request body accepted (bytes).
pub const MAX_BODY: usize = 1 << 20;

/// How `kpde serve` was started.
#[derive(Clone, Debug)]
pub struct Config {
    /// Problem files and folders of `.kpde` files for the gallery.
    pub paths: Vec<PathBuf>,
    /// The address to bind (an IP address or `localhost`).
    pub host: String,
    /// The port (0: any free port).
    pub port: u16,
    /// At most this many solves at once; more are answered 429.
    pub max_runs: usize,
    /// Refuse runs on grids of more points than this.
    pub max_points: usize,
    /// Refuse runs whose memory estimate is above this many bytes.
    pub max_memory: f64,
    /// The engine cost ratio for the automatic engine choice (as `kpde run` reads it).
    pub calibration: Calibration,
}

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A gallery path is unusable.
    #[error(transparent)]
    Gallery(#[from] GalleryError),
    /// `--host` is not an address.
    #[error("--host {host}: {message}")]
    Host {
        /// The value given.
        host: String,
        /// What was expected.
        message: String,
    },
    /// The address could not be bound.
    #[error("could not listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The runtime or the server failed.
    #[error("the server failed: {0}")]
    Io(#[from] std::io::Error),
}

impl ServeError {
    /// The CLI's exit code: 2 for bad options, 3 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            ServeError::Gallery(_) | ServeError::Host { .. } => 2,
            ServeError::Bind { .. } | ServeError::Io(_) => 3,
        }
    }
}

/// Whether `host` names only this machine (127.0.0.0/8, ::1, `localhost`).
pub fn is_loopback(host: &str) -> bool {
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|a| a.is_loopback())
}

/// Serve until SIGINT or SIGTERM: bind, call `ready` with the bound address and the gallery's
/// notes (files left out, and why), answer requests.
/// On a signal the running solves are cancelled, their event streams end with `cancelled`,
/// and the function returns once their threads have stopped.
pub fn serve(config: Config, ready: impl FnOnce(SocketAddr, &[String])) -> Result<(), ServeError> {
    let gallery = Gallery::new(&config.paths)?;
    let ip: std::net::IpAddr = match config.host.as_str() {
        "localhost" => std::net::Ipv4Addr::LOCALHOST.into(),
        h => h.parse().map_err(|e| ServeError::Host {
            host: h.to_string(),
            message: format!("{e}; expected an IP address such as 127.0.0.1 or 0.0.0.0"),
        })?,
    };
    let addr = SocketAddr::new(ip, config.port);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("kpde-serve")
        .enable_all()
        .build()?;
    let skipped = gallery.skipped.clone();
    let app = Arc::new(runs::App::new(config, gallery));
    runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .map_err(|source| ServeError::Bind {
                addr: addr.to_string(),
                source,
            })?;
        let signals = Signals::new()?;
        ready(listener.local_addr()?, &skipped);
        let router = api::router(app.clone());
        let stopping = app.clone();
        let shutdown = async move {
            signals.wait().await;
            // Every solve stops at the end of its step; its stream then ends with `cancelled`,
            // so the connections close and the graceful shutdown can finish.
            stopping.cancel_all();
        };
        // TCP_NODELAY: an event stream writes small pieces (a progress line, the final
        // `done`), and with Nagle's algorithm each waited for the client's delayed ACK, 40 ms
        // on Linux: a 0.05-s run's `done` came 40 ms after its last frame.
        let listener = axum::serve::ListenerExt::tap_io(listener, |tcp| {
            // Failing only costs latency.
            let _ = tcp.set_nodelay(true);
        });
        let server = axum::serve(listener, router).with_graceful_shutdown(shutdown);
        let app2 = app.clone();
        tokio::select! {
            r = server => r?,
            // A client that keeps an idle connection open does not hold the exit for long.
            _ = async move {
                app2.stopping().await;
                tokio::time::sleep(std::time::Duration::from_secs(5)).await;
            } => {}
        }
        Ok::<(), ServeError>(())
    })?;
    app.join_all();
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    Ok(())
}

/// SIGINT and SIGTERM, registered when made (before the first line is printed, so that a
/// signal right after it is caught, not fatal).
struct Signals {
    #[cfg(unix)]
    interrupt: tokio::signal::unix::Signal,
    #[cfg(unix)]
    terminate: tokio::signal::unix::Signal,
}

impl Signals {
    fn new() -> std::io::Result<Signals> {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            Ok(Signals {
                interrupt: signal(SignalKind::interrupt())?,
                terminate: signal(SignalKind::terminate())?,
            })
        }
        #[cfg(not(unix))]
        Ok(Signals {})
    }

    async fn wait(mut self) {
        #[cfg(unix)]
        tokio::select! {
            _ = self.interrupt.recv() => {}
            _ = self.terminate.recv() => {}
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}
