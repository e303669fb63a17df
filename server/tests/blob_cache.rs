//! The in-memory blob cache of downloads: a cached download is byte- and header-identical
//! to one read from disk (whole file, Range, If-None-Match), and the cache stays within its
//! byte bound by evicting the least recently used blob.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::model_bytes;
use reqwest::header::HeaderMap;
use transam_registry::storage::Sha256Hex;
use transam_testkit::registry::TestRegistry;

async fn upload(reg: &TestRegistry, bytes: &[u8]) -> String {
    reg.upload_model(bytes.to_vec(), "cell=line-1").await
}

/// (status, headers without `date`, body).
async fn download(
    reg: &TestRegistry,
    path: &str,
    extra: &[(&str, &str)],
) -> (u16, Vec<(String, String)>, Vec<u8>) {
    let mut req = reg.http.get(reg.url(path)).bearer_auth(&reg.cell);
    for (k, v) in extra {
        req = req.header(*k, *v);
    }
    let r = req.send().await.unwrap();
    let status = r.status().as_u16();
    let headers = comparable(r.headers());
    (status, headers, r.bytes().await.unwrap().to_vec())
}

fn comparable(h: &HeaderMap) -> Vec<(String, String)> {
    let mut v: Vec<(String, String)> = h
        .iter()
        // The date and each response's own request id differ by nature.
        .filter(|(k, _)| *k != "date" && *k != "x-request-id")
        .map(|(k, v)| (k.to_string(), v.to_str().unwrap().to_string()))
        .collect();
    v.sort();
    v
}

#[tokio::test]
async fn cached_downloads_equal_uncached_ones() {
    let cached = TestRegistry::start().await;
    let uncached = TestRegistry::start_with(|c| c.blob_cache_bytes = 0).await;
    let bytes = model_bytes(3, 0.3, 8, &[32, 32], 3);
    let digest = upload(&cached, &bytes).await;
    assert_eq!(upload(&uncached, &bytes).await, digest);
    let path = format!("/api/v1/models/{digest}/download");
    let d = Sha256Hex::parse(&digest).unwrap();
    let stats = |reg: &TestRegistry| reg.server.state().blob_cache.stats();

    // Uploads do not fill the cache: it fills on demand only.
    assert_eq!(stats(&cached).entries, 0);
    let first = download(&cached, &path, &[]).await; // miss: read from disk, then cached
    assert!(cached.server.state().blob_cache.contains(&d));
    let second = download(&cached, &path, &[]).await; // hit
    let from_disk = download(&uncached, &path, &[]).await;
    assert_eq!(first.0, 200);
    assert_eq!(first.2, bytes);
    assert_eq!(second, first);
    assert_eq!(from_disk, first);
    let s = stats(&cached);
    assert_eq!((s.entries, s.bytes, s.hits), (1, bytes.len(), 1));
    assert_eq!(stats(&uncached).entries, 0, "a zero bound caches nothing");

    // Range from the cache: the same 206 as from disk.
    for range in [
        "bytes=10-4000",
        "bytes=-100",
        &format!("bytes={}-", bytes.len() - 1),
    ] {
        let hit = download(&cached, &path, &[("range", range)]).await;
        let disk = download(&uncached, &path, &[("range", range)]).await;
        assert_eq!(hit.0, 206, "{range}");
        assert_eq!(hit, disk, "{range}");
    }
    let hit = download(&cached, &path, &[("range", "bytes=10-4000")]).await;
    assert_eq!(hit.2, &bytes[10..=4000]);
    assert!(hit.1.contains(&(
        "content-range".to_string(),
        format!("bytes 10-4000/{}", bytes.len())
    )));
    // Unsatisfiable range, conditional GET and If-Range against a cached blob.
    let etag = format!("\"{digest}\"");
    for extra in [
        vec![("range", format!("bytes={}-", bytes.len()))],
        vec![("if-none-match", etag.clone())],
        vec![
            ("range", "bytes=0-9".to_string()),
            ("if-range", "\"other\"".to_string()),
        ],
    ] {
        let extra: Vec<(&str, &str)> = extra.iter().map(|(k, v)| (*k, v.as_str())).collect();
        let hit = download(&cached, &path, &extra).await;
        let disk = download(&uncached, &path, &extra).await;
        assert_eq!(hit, disk, "{extra:?}");
    }
    assert!(stats(&cached).hits >= 8);

    // A digest that is not a registered model is 404 whether or not anything is cached.
    let (s, _, _) = download(
        &cached,
        &format!("/api/v1/models/{}/download", "0".repeat(64)),
        &[],
    )
    .await;
    assert_eq!(s, 404);
}

#[tokio::test]
async fn the_cache_evicts_the_least_recently_used_blob_within_its_bound() {
    // Three models of one architecture (equal sizes); room for two and a half.
    let files: Vec<Vec<u8>> = (0..3)
        .map(|i| model_bytes(10 + i, 0.1 * i as f64, 8, &[16], 2))
        .collect();
    let size = files[0].len();
    assert!(files.iter().all(|f| f.len() == size));
    let bound = 2 * size + size / 2;
    let reg = TestRegistry::start_with(|c| c.blob_cache_bytes = bound).await;
    let mut digests = Vec::new();
    for f in &files {
        digests.push(upload(&reg, f).await);
    }
    let cache = &reg.server.state().blob_cache;
    let key = |i: usize| Sha256Hex::parse(&digests[i]).unwrap();
    let path = |i: usize| format!("/api/v1/models/{}/download", digests[i]);

    for (i, file) in files.iter().enumerate() {
        let (s, _, body) = download(&reg, &path(i), &[]).await;
        assert_eq!((s, body.as_slice()), (200, file.as_slice()));
        assert!(cache.stats().bytes <= bound);
    }
    let s = cache.stats();
    assert_eq!((s.entries, s.bytes, s.evictions), (2, 2 * size, 1));
    assert!(!cache.contains(&key(0)), "model 0 was least recently used");
    assert!(cache.contains(&key(1)) && cache.contains(&key(2)));

    // Touch 1, then bring 0 back: now 2 is the least recently used and goes.
    download(&reg, &path(1), &[]).await;
    let (s, _, body) = download(&reg, &path(0), &[]).await;
    assert_eq!((s, body.as_slice()), (200, files[0].as_slice()));
    assert!(cache.contains(&key(0)) && cache.contains(&key(1)));
    assert!(!cache.contains(&key(2)));
    let s = cache.stats();
    assert_eq!((s.entries, s.bytes, s.evictions), (2, 2 * size, 2));

    // The model page reads through the same cache.
    let r = reg
        .http
        .get(reg.url(&format!("/models/{}", digests[2])))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert!(cache.contains(&key(2)));
    assert!(cache.stats().bytes <= bound);
}

#[tokio::test]
async fn a_blob_larger_than_one_read_streams_whole_and_in_ranges() {
    // More than the file store's 1 MiB chunk: the download is several reads.
    let uncached = TestRegistry::start_with(|c| c.blob_cache_bytes = 0).await;
    let bytes = model_bytes(5, 0.1, 8, &[512, 512], 2);
    assert!(bytes.len() > 2 * 1024 * 1024, "{}", bytes.len());
    let digest = upload(&uncached, &bytes).await;
    let path = format!("/api/v1/models/{digest}/download");
    let (status, _, body) = download(&uncached, &path, &[]).await;
    assert_eq!(status, 200);
    assert!(body == bytes, "the streamed body differs");
    for (range, start, end) in [
        ("bytes=100-", 100, bytes.len() - 1),
        ("bytes=1048570-2097160", 1_048_570, 2_097_160),
        (
            "bytes=-3000000",
            bytes.len().saturating_sub(3_000_000),
            bytes.len() - 1,
        ),
    ] {
        let (status, _, body) = download(&uncached, &path, &[("range", range)]).await;
        assert_eq!(status, 206, "{range}");
        assert!(
            body == bytes[start..=end],
            "{range}: the streamed range differs"
        );
    }
}
