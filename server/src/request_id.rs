//! The request id: every request carries one, in `x-request-id` both ways. A client's own
//! id (1 to 128 of `[A-Za-z0-9._:-]`) is kept, so that a cell's log and the registry's
//! audit log name the same request; anything else, or none, is replaced by one of the
//! server's: a random per-process prefix and a counter, which costs a read nothing worth
//! measuring (no randomness, no I/O per request). The audit log records it
//! (`crate::audit`).

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

use axum::extract::Request;
use axum::http::{HeaderName, HeaderValue};
use axum::middleware::Next;
use axum::response::Response;

/// The header, on requests and responses.
pub const HEADER: &str = "x-request-id";

/// The id of the request being served (a request extension).
#[derive(Debug, Clone)]
pub struct RequestId(pub String);

/// Whether a client's id is kept: 1 to 128 of `[A-Za-z0-9._:-]`.
fn acceptable(id: &[u8]) -> bool {
    (1..=128).contains(&id.len())
        && id
            .iter()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b':' | b'-'))
}

/// A fresh id: 8 random hex digits for this process, then a counter.
fn generate() -> String {
    static PREFIX: OnceLock<String> = OnceLock::new();
    static NEXT: AtomicU64 = AtomicU64::new(1);
    let prefix = PREFIX.get_or_init(|| {
        let mut buf = [0u8; 4];
        // Without OS randomness the ids are still unique within the process.
        let _ = getrandom::fill(&mut buf);
        hex::encode(buf)
    });
    format!("{prefix}-{}", NEXT.fetch_add(1, Ordering::Relaxed))
}

/// Middleware: tags the request with its id and answers with it.
pub async fn tag(mut req: Request, next: Next) -> Response {
    let kept = req
        .headers()
        .get(HEADER)
        .filter(|v| acceptable(v.as_bytes()))
        .cloned();
    let value = match kept {
        Some(v) => v,
        // Generated ids are ASCII digits, letters and a dash: always a valid header value.
        None => {
            HeaderValue::from_str(&generate()).unwrap_or_else(|_| HeaderValue::from_static("-"))
        }
    };
    let id = String::from_utf8_lossy(value.as_bytes()).into_owned();
    req.headers_mut()
        .insert(HeaderName::from_static(HEADER), value.clone());
    req.extensions_mut().insert(RequestId(id));
    let mut res = next.run(req).await;
    res.headers_mut()
        .insert(HeaderName::from_static(HEADER), value);
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_ids_are_kept_only_when_plain() {
        assert!(acceptable(b"cell-7:run-3.ep_2"));
        assert!(!acceptable(b""));
        assert!(!acceptable(b"a b"));
        assert!(!acceptable(b"x\n"));
        assert!(!acceptable(&[b'a'; 129]));
        let (a, b) = (generate(), generate());
        assert_ne!(a, b);
        assert!(acceptable(a.as_bytes()));
    }
}
