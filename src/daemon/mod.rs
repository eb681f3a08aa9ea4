//! The station daemon: owns the devices, runs sessions from a queue through the
//! pipeline, and serves an HTTP/JSON API and the operator console.
//!
//! * [`config`]: the station file, `station.toml`.
//! * [`state`]: the session table and every transition ([`state::Daemon`]).
//! * [`stages`]: the pipeline threads and the bounded channels between them
//!   ([`capture_stage`], [`frame_stages`], [`process_stages`]).
//! * [`preview`]: the live normal preview (over `ps::preview`); [`live`]: the PNGs the
//!   console shows.
//! * [`record`]: what is persisted per session, and the start-up scan that finds
//!   sessions a crash interrupted.
//! * [`http`]: the API (axum on tokio; the only async part), [`guard`]: the Host,
//!   Origin and content-type rules every request passes, [`names`]: validation of
//!   every client-supplied name and path.
//!
//! Crash safety rests on the capture journal (`stack::session`): a frame counts only
//! once its bytes and journal line are durable, so `kill -9` at any instant leaves a
//! session that resumes without losing or duplicating a frame. Everything after the
//! capture is recomputed from the frames on resume.

pub mod capture_stage;
pub mod config;
pub mod devices;
pub mod events;
pub mod frame_stages;
pub mod guard;
pub mod http;
pub mod live;
pub mod names;
pub mod preview;
pub mod process_stages;
pub mod record;
pub mod refusal;
pub mod stages;
pub mod state;

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use config::StationConfig;
pub use state::Daemon;

use crate::{atomic, Error, Result};

/// How long a shutdown waits for the capture in progress to turn its light off.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// Start the daemon and serve until SIGINT or SIGTERM. `ready` is told the bound address
/// (useful with port 0) once the API accepts connections.
pub fn run(config: StationConfig, ready: impl FnOnce(SocketAddr)) -> Result<()> {
    // Refuse an unsafe listen address before touching devices or disks.
    let addr = config.listen_addr()?;
    let listener =
        std::net::TcpListener::bind(addr).map_err(|e| Error::Invalid(format!("cannot listen on {addr}: {e}")))?;
    listener
        .set_nonblocking(true)
        .map_err(|e| Error::Invalid(format!("cannot listen on {addr}: {e}")))?;
    atomic::create_dir(&config.output_root)?;
    let root = config
        .output_root
        .canonicalize()
        .map_err(|e| Error::io("cannot resolve the output root", &config.output_root, e))?;
    let records = record::scan(&root)?;
    let (devices, summary, cal) = devices::open(&config)?;
    let queues = stages::Queues::new(config.queue_capacity);
    let daemon = Arc::new(Daemon::new(
        config,
        root,
        queues.capture_tx,
        queues.replay_tx,
        summary,
        records,
    ));
    stages::start(&daemon, devices, cal, queues.capture_rx, queues.replay_rx)?;
    daemon.resume_interrupted();

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("rgbn-http")
        .enable_all()
        .build()
        .map_err(|e| Error::Invalid(format!("cannot start the HTTP runtime: {e}")))?;
    let d = daemon.clone();
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::from_std(listener)
            .map_err(|e| Error::Invalid(format!("cannot listen on {addr}: {e}")))?;
        let bound = listener
            .local_addr()
            .map_err(|e| Error::Invalid(format!("cannot listen on {addr}: {e}")))?;
        ready(bound);
        let rules = guard::Guard::new(bound, &d.config.allowed_hosts, &d.config.allowed_origins);
        let server = axum::serve(listener, http::router(d.clone(), rules));
        let stop = d.clone();
        let signalled = Arc::new(tokio::sync::Notify::new());
        let told = signalled.clone();
        let mut server = tokio::spawn(async move {
            server
                .with_graceful_shutdown(async move {
                    shutdown_signal().await;
                    stop.shutdown();
                    // Wake event streams and long polls so they end.
                    stop.events.publish("shutdown", "", serde_json::json!({}));
                    told.notify_one();
                })
                .await
        });
        let grace = async {
            signalled.notified().await;
            tokio::time::sleep(Duration::from_secs(5)).await;
        };
        tokio::select! {
            r = &mut server => {
                r.map_err(|e| Error::Invalid(format!("HTTP server: {e}")))?
                    .map_err(|e| Error::Invalid(format!("HTTP server: {e}")))?;
            }
            () = grace => tracing::warn!("HTTP connections still open 5 s after the signal; stopping anyway"),
        }
        Ok::<(), Error>(())
    })?;
    // Let the capture in progress stop at its frame boundary, lights off; every other
    // stage is safe to stop anywhere.
    let t = Instant::now();
    while daemon.capturing() && t.elapsed() < SHUTDOWN_GRACE {
        std::thread::sleep(Duration::from_millis(20));
    }
    rt.shutdown_timeout(Duration::from_secs(1));
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        tokio::signal::ctrl_c().await.ok();
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = term => {},
    }
}
