//! A bounded in-memory cache of model blobs for downloads.
//!
//! Blobs are content-addressed and immutable, so an entry can never be stale: the cache
//! needs no invalidation, only a size bound. Entries are `Bytes`, so a hit hands the
//! response body a reference-counted view of the same memory (no copy, no allocation), and
//! a Range response is a slice of it. The cache fills only on demand (a download or a
//! model page), which keeps the idle footprint of the server unchanged; least recently
//! used entries are evicted once the total size would exceed the bound. A blob larger
//! than the whole bound is served from disk and never cached.
//!
//! Only blobs of registered models are inserted (callers check the database first), and
//! models are never deleted, so a hit also proves that the digest names a model.
//!
//! A download that misses streams the blob from the store ([`BlobCache::fill_from`]): the
//! chunks go to the client as they arrive and, when the blob fits the bound, are also
//! collected and inserted with the last one. A download cut short inserts nothing.
//!
//! Why a mutex around an LRU list rather than a sharded concurrent cache: the bound must
//! be exact in bytes (it is what keeps RSS under the load target), a hit holds the lock
//! only for a hash lookup and a pointer move, and a miss costs a read of the whole blob
//! from the store anyway.

use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use crate::storage::{ByteStream, Sha256Hex};
use axum::body::Bytes;
use futures_util::Stream;
use hashlink::LruCache;

/// Default bound: 128 MiB — about 140 one-megabyte models, and small enough that the
/// registry stays under the 200 MB RSS target of the load benchmark even when every
/// cached blob is resident.
pub const DEFAULT_BLOB_CACHE_BYTES: usize = 128 * 1024 * 1024;

/// Counters of a [`BlobCache`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BlobCacheStats {
    pub entries: usize,
    /// Sum of the cached blobs' sizes.
    pub bytes: usize,
    pub max_bytes: usize,
    pub hits: u64,
    pub misses: u64,
    pub evictions: u64,
}

struct Inner {
    lru: LruCache<Sha256Hex, Bytes>,
    stats: BlobCacheStats,
}

/// See the module documentation.
pub struct BlobCache {
    inner: Mutex<Inner>,
}

impl std::fmt::Debug for BlobCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BlobCache")
            .field("stats", &self.stats())
            .finish()
    }
}

impl BlobCache {
    /// A cache holding at most `max_bytes` of blobs (0 disables it).
    pub fn new(max_bytes: usize) -> Self {
        BlobCache {
            inner: Mutex::new(Inner {
                lru: LruCache::new_unbounded(),
                stats: BlobCacheStats {
                    max_bytes,
                    ..BlobCacheStats::default()
                },
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        // A panic while holding the lock cannot leave the map inconsistent (every update
        // is a single map operation plus counters), so a poisoned lock is still usable.
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The cached blob, marked as most recently used; counts a hit or a miss.
    pub fn get(&self, digest: &Sha256Hex) -> Option<Bytes> {
        let mut inner = self.lock();
        let found = inner.lru.get(digest).cloned();
        match found {
            Some(_) => inner.stats.hits += 1,
            None => inner.stats.misses += 1,
        }
        found
    }

    /// Caches a blob, evicting least recently used entries to stay within the bound.
    /// Returns false (and caches nothing) when the blob alone exceeds the bound.
    pub fn insert(&self, digest: Sha256Hex, bytes: Bytes) -> bool {
        let mut inner = self.lock();
        let size = bytes.len();
        if size > inner.stats.max_bytes {
            return false;
        }
        if let Some(old) = inner.lru.remove(&digest) {
            // A concurrent miss already inserted the same (identical) bytes.
            inner.stats.bytes -= old.len();
        }
        while inner.stats.bytes + size > inner.stats.max_bytes {
            match inner.lru.remove_lru() {
                Some((_, evicted)) => {
                    inner.stats.bytes -= evicted.len();
                    inner.stats.evictions += 1;
                }
                None => break,
            }
        }
        inner.lru.insert(digest, bytes);
        inner.stats.bytes += size;
        inner.stats.entries = inner.lru.len();
        true
    }

    /// `stream`, the whole blob of `len` bytes read from the store, passed through; once
    /// `len` bytes have passed without an error, they are cached if they fit the bound.
    pub fn fill_from(
        self: &Arc<Self>,
        digest: Sha256Hex,
        len: u64,
        stream: ByteStream,
    ) -> ByteStream {
        match usize::try_from(len) {
            Ok(len) if len <= self.lock().stats.max_bytes => Box::pin(Fill {
                inner: stream,
                collected: Vec::with_capacity(len),
                len,
                digest: Some(digest),
                cache: Arc::clone(self),
            }),
            _ => stream,
        }
    }

    /// Whether the blob is cached (does not count as a use).
    pub fn contains(&self, digest: &Sha256Hex) -> bool {
        self.lock().lru.contains_key(digest)
    }

    pub fn stats(&self) -> BlobCacheStats {
        let inner = self.lock();
        BlobCacheStats {
            entries: inner.lru.len(),
            ..inner.stats
        }
    }
}

/// See [`BlobCache::fill_from`].
struct Fill {
    inner: ByteStream,
    collected: Vec<u8>,
    len: usize,
    /// `None` once the blob is cached, or the stream failed or delivered more than `len`
    /// bytes.
    digest: Option<Sha256Hex>,
    cache: Arc<BlobCache>,
}

impl Stream for Fill {
    type Item = std::io::Result<Bytes>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        let this = &mut *self;
        let polled = this.inner.as_mut().poll_next(cx);
        match &polled {
            Poll::Ready(Some(Ok(chunk))) if this.collected.len() + chunk.len() <= this.len => {
                this.collected.extend_from_slice(chunk);
                // Inserted with the last chunk, before it is sent: hyper drops a body once
                // Content-Length bytes are out, without polling it for its end.
                if this.collected.len() == this.len
                    && let Some(digest) = this.digest.take()
                {
                    let bytes = Bytes::from(std::mem::take(&mut this.collected));
                    this.cache.insert(digest, bytes);
                }
            }
            Poll::Ready(Some(_)) => this.digest = None,
            Poll::Ready(None) | Poll::Pending => {}
        }
        polled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(tag: u8, len: usize) -> (Sha256Hex, Bytes) {
        let bytes = vec![tag; len];
        (Sha256Hex::of(&bytes), Bytes::from(bytes))
    }

    #[test]
    fn evicts_least_recently_used_within_the_bound() {
        let cache = BlobCache::new(10);
        let (a, ab) = blob(1, 4);
        let (b, bb) = blob(2, 4);
        let (c, cb) = blob(3, 4);
        assert!(cache.insert(a.clone(), ab.clone()));
        assert!(cache.insert(b.clone(), bb));
        // Touch a, so b is the least recently used when c needs room.
        assert_eq!(cache.get(&a).as_deref(), Some(ab.as_ref()));
        assert!(cache.insert(c.clone(), cb));
        assert!(cache.contains(&a) && cache.contains(&c));
        assert!(!cache.contains(&b), "b was least recently used");
        let s = cache.stats();
        assert_eq!((s.entries, s.bytes, s.evictions), (2, 8, 1));
        assert!(s.bytes <= s.max_bytes);
        assert_eq!(cache.get(&b), None);
        assert_eq!((cache.stats().hits, cache.stats().misses), (1, 1));
    }

    #[test]
    fn a_blob_larger_than_the_bound_is_not_cached_and_evicts_nothing() {
        let cache = BlobCache::new(10);
        let (a, ab) = blob(1, 6);
        let (big, bigb) = blob(2, 11);
        assert!(cache.insert(a.clone(), ab));
        assert!(!cache.insert(big.clone(), bigb));
        assert!(cache.contains(&a) && !cache.contains(&big));
        assert_eq!(cache.stats().bytes, 6);
        // One that needs every other entry gone still fits.
        let (c, cb) = blob(3, 10);
        assert!(cache.insert(c.clone(), cb));
        assert_eq!(
            (
                cache.stats().entries,
                cache.stats().bytes,
                cache.stats().evictions
            ),
            (1, 10, 1)
        );
    }

    #[test]
    fn reinserting_the_same_blob_does_not_double_count() {
        let cache = BlobCache::new(100);
        let (a, ab) = blob(1, 30);
        assert!(cache.insert(a.clone(), ab.clone()));
        assert!(cache.insert(a.clone(), ab));
        assert_eq!((cache.stats().entries, cache.stats().bytes), (1, 30));
    }

    #[test]
    fn a_zero_bound_disables_the_cache() {
        let cache = BlobCache::new(0);
        let (a, ab) = blob(1, 1);
        assert!(!cache.insert(a.clone(), ab));
        assert_eq!(cache.get(&a), None);
        assert_eq!(cache.stats().entries, 0);
    }

    fn chunks(parts: Vec<std::io::Result<Bytes>>) -> ByteStream {
        Box::pin(futures_util::stream::iter(parts))
    }

    async fn drain(mut stream: ByteStream) -> Vec<u8> {
        use futures_util::StreamExt;
        let mut out = Vec::new();
        while let Some(Ok(chunk)) = stream.next().await {
            out.extend_from_slice(&chunk);
        }
        out
    }

    #[tokio::test]
    async fn a_streamed_miss_fills_the_cache_only_when_it_ends_whole() {
        let (d, bytes) = blob(7, 1000);
        let parts = || vec![Ok(bytes.slice(..300)), Ok(bytes.slice(300..))];
        let cache = Arc::new(BlobCache::new(4096));

        // Passed through unchanged, then cached.
        let out = drain(cache.fill_from(d.clone(), 1000, chunks(parts()))).await;
        assert_eq!(out, bytes);
        assert_eq!(cache.get(&d), Some(bytes.clone()));

        // A stream that fails, is cut short, overshoots in a chunk, or is dropped
        // half-read caches nothing.
        let broken: Vec<Vec<std::io::Result<Bytes>>> = vec![
            vec![
                Ok(bytes.slice(..300)),
                Err(std::io::Error::other("store went away")),
            ],
            vec![Ok(bytes.slice(..300))],
            vec![Ok(bytes.slice(..300)), Ok(bytes.clone())],
        ];
        for parts in broken {
            let cache = Arc::new(BlobCache::new(4096));
            drain(cache.fill_from(d.clone(), 1000, chunks(parts))).await;
            assert!(!cache.contains(&d));
        }
        let cache = Arc::new(BlobCache::new(4096));
        let mut half = cache.fill_from(d.clone(), 1000, chunks(parts()));
        futures_util::StreamExt::next(&mut half).await;
        drop(half);
        assert!(!cache.contains(&d));

        // Larger than the bound: passed through, never collected.
        let small = Arc::new(BlobCache::new(999));
        assert_eq!(
            drain(small.fill_from(d.clone(), 1000, chunks(parts()))).await,
            bytes
        );
        assert_eq!(small.stats().entries, 0);
    }
}
