//! The serving loop: accepts TCP connections and serves each with hyper's HTTP/1
//! connection, whose header-read timer bounds slow headers and idle keep-alive alike.
//!
//! `axum::serve` gives hyper no timer, so it has no header timeout at all: a client that
//! sends its request head one byte a second (slowloris), or opens a connection and sends
//! nothing, holds that connection for ever. hyper starts the timer whenever it begins to
//! wait for a request head — on a new connection and again after each response on a
//! keep-alive one — so [`crate::limits::LimitsConfig::header_timeout`] is both the header
//! bound and the idle keep-alive bound. Everything after the head (body timeouts, rate
//! limits, the upload cap) is the router's, in [`crate::limits`].

use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::time::Duration;

use axum::Router;
use axum::body::Body;
use axum::extract::ConnectInfo;
use axum::http::Request;
use axum::serve::Listener;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tower::ServiceExt;

/// Serves `app` on `listener` until `stop` resolves, then stops accepting and waits for
/// the open connections to finish their requests (idle ones close at once; the timeouts
/// bound the others). Each request carries `ConnectInfo<SocketAddr>` of its peer.
pub async fn serve(
    mut listener: TcpListener,
    app: Router,
    header_timeout: Option<Duration>,
    stop: impl Future<Output = ()>,
) -> io::Result<()> {
    let mut http = hyper::server::conn::http1::Builder::new();
    http.timer(TokioTimer::new())
        .header_read_timeout(header_timeout);
    let graceful = GracefulShutdown::new();
    let mut stop = std::pin::pin!(stop);
    loop {
        // axum's `Listener::accept` retries by itself on transient errors and backs off
        // when out of file descriptors, so it never fails.
        let (stream, peer) = tokio::select! {
            accepted = Listener::accept(&mut listener) => accepted,
            () = &mut stop => break,
        };
        let service = app.clone().map_request(move |req: Request<Incoming>| {
            let mut req = req.map(Body::new);
            req.extensions_mut().insert(ConnectInfo(peer));
            req
        });
        let conn = http.serve_connection(TokioIo::new(stream), TowerToHyperService::new(service));
        let conn = graceful.watch(conn);
        tokio::spawn(async move {
            if let Err(e) = conn.await {
                // Header timeouts, resets and malformed requests: the client's problem.
                tracing::debug!(%peer, error = %e, "connection closed with an error");
            }
        });
    }
    drop(listener);
    graceful.shutdown().await;
    Ok(())
}

/// The peer address of a request served by [`serve`] (none for a router called directly,
/// e.g. with `oneshot` in a test).
pub fn peer_addr<B>(req: &Request<B>) -> Option<SocketAddr> {
    req.extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map(|ConnectInfo(addr)| *addr)
}
