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
//! Why a mutex around an LRU list rather than a sharded concurrent cache: the bound must
//! be exact in bytes (it is what keeps RSS under the load target), a hit holds the lock
//! only for a hash lookup and a pointer move, and a miss costs a disk read of the whole
//! blob anyway.

use std::sync::Mutex;

use crate::storage::Sha256Hex;
use axum::body::Bytes;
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
}
