//! Slowloris load for `server/bench/slowloris.sh`: holds N connections to a server open,
//! each sending an endless request head one byte per PACE_MS, and reconnecting at once
//! when the server closes it. Prints one `SLOW ...` line of counts at the end.
//!
//! Usage: slowloris ADDR CONNECTIONS SECONDS [PACE_MS]   (e.g. 127.0.0.1:8080 500 30 1000)

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

#[derive(Default)]
struct Counts {
    opened: AtomicU64,
    connect_errors: AtomicU64,
    cut_by_server: AtomicU64,
    bytes: AtomicU64,
    /// Connection lifetimes of those the server cut, in ms (sum, for the mean).
    lifetime_ms: AtomicU64,
}

/// The head never ends: a request line, then one short header after another.
fn head_byte(i: u64) -> u8 {
    const START: &[u8] = b"GET /health HTTP/1.1\r\nHost: slowloris\r\n";
    const LINE: &[u8] = b"X-Slow: a\r\n";
    let i = i as usize;
    if i < START.len() {
        START[i]
    } else {
        LINE[(i - START.len()) % LINE.len()]
    }
}

async fn one(addr: SocketAddr, until: Instant, pace: Duration, counts: Arc<Counts>) {
    while Instant::now() < until {
        let mut s = match TcpStream::connect(addr).await {
            Ok(s) => s,
            Err(_) => {
                counts.connect_errors.fetch_add(1, Ordering::Relaxed);
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        counts.opened.fetch_add(1, Ordering::Relaxed);
        let opened = Instant::now();
        let mut buf = [0u8; 1024];
        let mut i = 0u64;
        let cut = loop {
            if Instant::now() >= until {
                break false;
            }
            if s.write_all(&[head_byte(i)]).await.is_err() {
                break true;
            }
            i += 1;
            counts.bytes.fetch_add(1, Ordering::Relaxed);
            match tokio::time::timeout(pace, s.read(&mut buf)).await {
                Err(_) => {}
                Ok(_) => break true, // EOF, reset or an error response: the server acted
            }
        };
        if cut {
            counts.cut_by_server.fetch_add(1, Ordering::Relaxed);
            counts
                .lifetime_ms
                .fetch_add(opened.elapsed().as_millis() as u64, Ordering::Relaxed);
        }
    }
}

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: slowloris ADDR CONNECTIONS SECONDS [PACE_MS]";
    let (Some(addr), Some(n), Some(secs)) = (
        args.get(1).and_then(|a| a.parse::<SocketAddr>().ok()),
        args.get(2).and_then(|a| a.parse::<usize>().ok()),
        args.get(3).and_then(|a| a.parse::<u64>().ok()),
    ) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let pace = Duration::from_millis(args.get(4).and_then(|a| a.parse().ok()).unwrap_or(1000));
    let until = Instant::now() + Duration::from_secs(secs);
    let counts = Arc::new(Counts::default());
    let tasks: Vec<_> = (0..n)
        .map(|_| tokio::spawn(one(addr, until, pace, counts.clone())))
        .collect();
    for t in tasks {
        let _ = t.await;
    }
    let cut = counts.cut_by_server.load(Ordering::Relaxed);
    let mean_life = if cut > 0 {
        counts.lifetime_ms.load(Ordering::Relaxed) as f64 / cut as f64 / 1000.0
    } else {
        0.0
    };
    println!(
        "SLOW connections={n} pace_ms={} opened={} cut_by_server={cut} mean_s_before_cut={mean_life:.1} connect_errors={} head_bytes_sent={}",
        pace.as_millis(),
        counts.opened.load(Ordering::Relaxed),
        counts.connect_errors.load(Ordering::Relaxed),
        counts.bytes.load(Ordering::Relaxed),
    );
}
