//! Content-addressed blob storage: a directory (the default, under the data directory) or
//! an S3-compatible object store (`--blob-store s3://BUCKET/PREFIX`, the `s3` feature).
//!
//! Layout (both stores): `blobs/sha256/ab/cdef…` (the first two hex digits as a fan-out
//! directory) and `tmp/` for uploads in progress. An upload is written under a temp name
//! while it is hashed, validated by the caller, then moved to its content address (the
//! same bytes always land on the same key, so two replicas racing is harmless) — and only
//! then does the caller insert the database row. On the file system the move is fsync,
//! rename, fsync of the directory; on S3 a multipart upload, then a copy and a delete.
//! A crash at any point leaves a temp object or an unreferenced blob, removed by
//! [`BlobStore::sweep`] once it is older than the sweep grace (a fresh one may be another
//! replica's upload in progress).

use std::collections::HashSet;
use std::io;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime};

use axum::body::Bytes;
use futures_util::StreamExt;
use futures_util::stream::BoxStream;
use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;

#[cfg(feature = "s3")]
mod s3;

/// A lowercase hex sha256 digest, validated.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Sha256Hex(String);

impl Sha256Hex {
    /// Accepts exactly 64 lowercase hex digits.
    pub fn parse(s: &str) -> Option<Self> {
        (s.len() == 64 && s.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')))
            .then(|| Sha256Hex(s.to_string()))
    }

    pub fn of(bytes: &[u8]) -> Self {
        Sha256Hex(hex::encode(Sha256::digest(bytes)))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The raw 32 bytes (for the base64 form of `Repr-Digest`).
    pub fn to_bytes(&self) -> [u8; 32] {
        let mut out = [0u8; 32];
        // Cannot fail: the string was validated or produced as 64 hex digits.
        let _ = hex::decode_to_slice(&self.0, &mut out);
        out
    }
}

impl std::fmt::Display for Sha256Hex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Default of `--blob-sweep-grace-secs`: an unreferenced blob or temp upload is removed
/// only once it is older than this, so a sweep never races an upload in progress on
/// another replica (an upload is bounded by the body timeouts, far below an hour).
pub const DEFAULT_SWEEP_GRACE: Duration = Duration::from_secs(3600);

/// Where the blobs live: the value of `--blob-store`.
#[derive(Clone, PartialEq, Eq)]
pub enum BlobStoreSpec {
    /// `file://DIR`: `DIR/blobs/sha256/…` and `DIR/tmp/` (by default DIR is `--data`).
    File(PathBuf),
    /// `s3://BUCKET/PREFIX`: `PREFIX/blobs/sha256/…` and `PREFIX/tmp/` in the bucket;
    /// endpoint, region and credentials from the AWS_* environment variables.
    S3 {
        bucket: String,
        prefix: String,
        /// object_store configuration keys set over the environment's (`aws_endpoint`,
        /// `aws_allow_http`, …): a program or a test with several stores at once.
        options: Vec<(String, String)>,
    },
}

impl BlobStoreSpec {
    /// Parses `file://DIR` or `s3://BUCKET[/PREFIX]`.
    pub fn parse(spec: &str) -> Result<Self, String> {
        if let Some(dir) = spec.strip_prefix("file://") {
            if dir.is_empty() {
                return Err(format!("{spec:?}: file:// needs a directory"));
            }
            return Ok(BlobStoreSpec::File(PathBuf::from(dir)));
        }
        if let Some(rest) = spec.strip_prefix("s3://") {
            let (bucket, prefix) = rest.split_once('/').unwrap_or((rest, ""));
            let ok = (3..=63).contains(&bucket.len())
                && bucket.bytes().all(|b| {
                    b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-' || b == b'.'
                });
            if !ok {
                return Err(format!(
                    "{spec:?}: {bucket:?} is not an S3 bucket name (3-63 of a-z 0-9 . -)"
                ));
            }
            return Ok(BlobStoreSpec::S3 {
                bucket: bucket.to_string(),
                prefix: prefix.trim_matches('/').to_string(),
                options: Vec::new(),
            });
        }
        let scheme = spec.split_once("://").map_or(spec, |(s, _)| s);
        Err(format!(
            "{spec:?}: unknown scheme {scheme:?}; expected file://DIR or s3://BUCKET/PREFIX"
        ))
    }
}

/// The option values may be credentials: only their keys are shown.
impl std::fmt::Debug for BlobStoreSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BlobStoreSpec::File(_) => write!(f, "{self}"),
            BlobStoreSpec::S3 { options, .. } => {
                let keys: Vec<&str> = options.iter().map(|(k, _)| k.as_str()).collect();
                write!(f, "{self} (options {keys:?})")
            }
        }
    }
}

impl std::fmt::Display for BlobStoreSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BlobStoreSpec::File(dir) => write!(f, "file://{}", dir.display()),
            BlobStoreSpec::S3 { bucket, prefix, .. } if prefix.is_empty() => {
                write!(f, "s3://{bucket}")
            }
            BlobStoreSpec::S3 { bucket, prefix, .. } => write!(f, "s3://{bucket}/{prefix}"),
        }
    }
}

/// A blob store operation that failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The local file system (a 500, as before there was a choice of stores).
    #[error("{0}")]
    Io(#[from] io::Error),
    /// The remote store failed or is unreachable (a 503 `blob-store-unavailable`).
    #[error("blob store {store}: {detail}")]
    Unavailable { store: String, detail: String },
}

impl From<StoreError> for crate::ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Io(e) => e.into(),
            e @ StoreError::Unavailable { .. } => {
                crate::ApiError::unavailable("blob-store-unavailable", e.to_string())
            }
        }
    }
}

/// The file store: `DIR/blobs/sha256` and `DIR/tmp`.
#[derive(Debug)]
pub struct FileStore {
    blobs: PathBuf,
    tmp: PathBuf,
}

#[derive(Debug)]
enum Backend {
    File(FileStore),
    #[cfg(feature = "s3")]
    S3(s3::S3Store),
}

/// The blob store the server uses (see the module documentation).
#[derive(Debug)]
pub struct BlobStore {
    backend: Backend,
    spec: BlobStoreSpec,
    grace: Duration,
    /// Names this process's temp uploads apart from other replicas' on a shared store.
    replica: String,
    next_tmp: AtomicU64,
}

impl BlobStore {
    /// The file store of a data directory (creates `DIR/blobs/sha256` and `DIR/tmp`).
    pub fn open(data_dir: &Path) -> io::Result<Self> {
        let blobs = data_dir.join("blobs").join("sha256");
        let tmp = data_dir.join("tmp");
        std::fs::create_dir_all(&blobs)?;
        std::fs::create_dir_all(&tmp)?;
        Ok(Self::with_backend(
            Backend::File(FileStore { blobs, tmp }),
            BlobStoreSpec::File(data_dir.to_path_buf()),
            DEFAULT_SWEEP_GRACE,
        ))
    }

    fn with_backend(backend: Backend, spec: BlobStoreSpec, grace: Duration) -> Self {
        let mut tag = [0u8; 6];
        // A clash of two replicas' temp names needs the same random tag *and* counter;
        // without randomness the pid still tells processes on one host apart.
        let replica = match getrandom::fill(&mut tag) {
            Ok(()) => format!("{}-{}", std::process::id(), hex::encode(tag)),
            Err(_) => std::process::id().to_string(),
        };
        BlobStore {
            backend,
            spec,
            grace,
            replica,
            next_tmp: AtomicU64::new(0),
        }
    }

    /// Opens the store `spec` names and checks that it answers (start-up: the error
    /// names `--blob-store`). `grace` is the sweep grace.
    pub async fn connect(spec: &BlobStoreSpec, grace: Duration) -> Result<Self, String> {
        let store = match spec {
            BlobStoreSpec::File(dir) => {
                let mut store = Self::open(dir).map_err(|e| {
                    format!("--blob-store {spec}: cannot create blobs/ and tmp/: {e}")
                })?;
                store.grace = grace;
                store
            }
            #[cfg(feature = "s3")]
            BlobStoreSpec::S3 {
                bucket,
                prefix,
                options,
            } => {
                let s3 = s3::S3Store::new(bucket, prefix, options)
                    .map_err(|e| format!("--blob-store {spec}: {e}"))?;
                Self::with_backend(Backend::S3(s3), spec.clone(), grace)
            }
            #[cfg(not(feature = "s3"))]
            BlobStoreSpec::S3 { .. } => {
                return Err(format!(
                    "--blob-store {spec}: this build has no S3 support (the transam-registry \
                     `s3` feature is off); use file://DIR"
                ));
            }
        };
        store
            .check()
            .await
            .map_err(|e| format!("--blob-store {spec} is not usable: {e}"))?;
        Ok(store)
    }

    /// What `--blob-store` named (`file://…` or `s3://…`).
    pub fn spec(&self) -> &BlobStoreSpec {
        &self.spec
    }

    /// The file store, when this is one (backup, integrity checks, tests).
    pub fn file(&self) -> Option<&FileStore> {
        match &self.backend {
            Backend::File(f) => Some(f),
            #[cfg(feature = "s3")]
            Backend::S3(_) => None,
        }
    }

    /// Whether the store answers: a directory listing, or one page of an S3 listing
    /// (which, unlike a HEAD, tells a missing bucket and refused credentials apart).
    pub async fn check(&self) -> Result<(), StoreError> {
        match &self.backend {
            Backend::File(f) => {
                tokio::fs::metadata(&f.blobs).await?;
                tokio::fs::metadata(&f.tmp).await?;
                Ok(())
            }
            #[cfg(feature = "s3")]
            Backend::S3(s) => s.check().await.map_err(|e| self.unavailable(e)),
        }
    }

    #[cfg(feature = "s3")]
    fn unavailable(&self, e: impl std::fmt::Display) -> StoreError {
        StoreError::Unavailable {
            store: self.spec.to_string(),
            detail: e.to_string(),
        }
    }

    /// Starts an upload under a new temp name, removed on drop unless persisted.
    pub async fn begin_upload(&self) -> Result<Upload, StoreError> {
        let n = self.next_tmp.fetch_add(1, Ordering::Relaxed);
        let name = format!("upload-{}-{n}.part", self.replica);
        let sink = match &self.backend {
            Backend::File(f) => {
                let path = f.tmp.join(name);
                let file = tokio::fs::OpenOptions::new()
                    .write(true)
                    .create_new(true)
                    .open(&path)
                    .await?;
                Sink::File {
                    file: Some(file),
                    path,
                }
            }
            #[cfg(feature = "s3")]
            Backend::S3(s) => Sink::S3(s.begin(&name).await.map_err(|e| self.unavailable(e))?),
        };
        Ok(Upload {
            sink,
            hasher: Sha256::new(),
            len: 0,
            persisted: false,
        })
    }

    /// Reads a whole blob.
    pub async fn read(&self, digest: &Sha256Hex) -> Result<Bytes, StoreError> {
        match &self.backend {
            Backend::File(f) => Ok(Bytes::from(tokio::fs::read(f.path_of(digest)).await?)),
            #[cfg(feature = "s3")]
            Backend::S3(s) => s.read(digest).await.map_err(|e| self.unavailable(e)),
        }
    }

    /// Streams the bytes `range` of a blob (end exclusive; the caller has checked it
    /// against the blob's registered length — `0..len` for the whole blob) as the store
    /// delivers them: a download that missed the cache never holds the whole blob. An
    /// error after the first chunk ends the stream with it (the client sees a short body
    /// against its Content-Length).
    pub async fn read_stream(
        &self,
        digest: &Sha256Hex,
        range: Range<u64>,
    ) -> Result<ByteStream, StoreError> {
        match &self.backend {
            Backend::File(f) => {
                // Opened here, so a missing file is an error before any header is sent.
                let file = tokio::fs::File::open(f.path_of(digest)).await?;
                Ok(file_chunks(file.into_std().await, range))
            }
            #[cfg(feature = "s3")]
            Backend::S3(s) => Ok(s
                .read_stream(digest, range)
                .await
                .map_err(|e| self.unavailable(e))?
                .map(|chunk| chunk.map_err(io::Error::other))
                .boxed()),
        }
    }

    /// Removes every temp upload and every blob whose digest is not in `referenced` (an
    /// upload that crashed between the move and the database insert) — each only once it
    /// is older than the sweep grace. Returns (temp uploads removed, orphan blobs removed).
    pub async fn sweep(&self, referenced: &HashSet<String>) -> Result<(usize, usize), StoreError> {
        match &self.backend {
            Backend::File(f) => {
                let (f_blobs, f_tmp) = (f.blobs.clone(), f.tmp.clone());
                let (referenced, grace) = (referenced.clone(), self.grace);
                tokio::task::spawn_blocking(move || {
                    FileStore {
                        blobs: f_blobs,
                        tmp: f_tmp,
                    }
                    .sweep(&referenced, grace)
                })
                .await
                .map_err(io::Error::other)?
                .map_err(StoreError::Io)
            }
            #[cfg(feature = "s3")]
            Backend::S3(s) => s
                .sweep(referenced, self.grace)
                .await
                .map_err(|e| self.unavailable(e)),
        }
    }
}

impl FileStore {
    /// Moves a finished upload to its content address (see [`Upload::persist`]).
    async fn persist(
        &self,
        mut file: tokio::fs::File,
        src: PathBuf,
        digest: &Sha256Hex,
    ) -> io::Result<()> {
        let f = self;
        file.flush().await?;
        file.sync_all().await?;
        drop(file);
        let target = f.path_of(digest);
        let blobs_root = f.blobs.clone();
        tokio::task::spawn_blocking(move || -> io::Result<()> {
            let fan = target
                .parent()
                .ok_or_else(|| io::Error::other("blob path has no parent"))?;
            if !fan.exists() {
                std::fs::create_dir_all(fan)?;
                sync_dir(&blobs_root)?;
            }
            std::fs::rename(&src, &target)?;
            sync_dir(fan)
        })
        .await
        .map_err(io::Error::other)?
    }
}

/// A blob's bytes as they arrive from the store.
pub type ByteStream = BoxStream<'static, io::Result<Bytes>>;

/// Bytes read from a file per chunk of a streamed download (a typical model is one chunk).
const FILE_CHUNK_BYTES: u64 = 1024 * 1024;

/// The bytes `range` of a file as a stream of chunks, each read (seek and read) in one trip
/// to tokio's blocking pool. tokio's `File` takes a trip per call and copies through its
/// own buffer: with it, a 1 MB download from disk took 1.45× the server CPU of one whole
/// `tokio::fs::read` (`server/bench/download_ab.sh`, cache off; docs/registry.md).
fn file_chunks(file: std::fs::File, range: Range<u64>) -> ByteStream {
    let end = range.end;
    futures_util::stream::try_unfold((file, range.start), move |(mut file, at)| async move {
        if at >= end {
            return Ok(None);
        }
        let n = (end - at).min(FILE_CHUNK_BYTES) as usize;
        let (file, buf) = tokio::task::spawn_blocking(move || -> io::Result<_> {
            use std::io::{Read, Seek};
            file.seek(io::SeekFrom::Start(at))?;
            let mut buf = vec![0u8; n];
            file.read_exact(&mut buf)?;
            Ok((file, buf))
        })
        .await
        .map_err(io::Error::other)??;
        Ok(Some((Bytes::from(buf), (file, at + n as u64))))
    })
    .boxed()
}

/// Whether a file or object last modified at `modified` is older than `grace`.
fn older_than(modified: SystemTime, grace: Duration) -> bool {
    SystemTime::now()
        .duration_since(modified)
        .is_ok_and(|age| age >= grace)
}

impl FileStore {
    pub fn tmp_dir(&self) -> &Path {
        &self.tmp
    }

    /// Where the blob with this digest lives.
    pub fn path_of(&self, digest: &Sha256Hex) -> PathBuf {
        fan_out(&self.blobs, digest)
    }

    fn sweep(&self, referenced: &HashSet<String>, grace: Duration) -> io::Result<(usize, usize)> {
        let old = |entry: &std::fs::DirEntry| -> io::Result<bool> {
            Ok(older_than(entry.metadata()?.modified()?, grace))
        };
        let mut tmp_removed = 0;
        for entry in std::fs::read_dir(&self.tmp)? {
            let entry = entry?;
            if !old(&entry)? {
                continue;
            }
            let path = entry.path();
            if entry.file_type()?.is_dir() {
                std::fs::remove_dir_all(&path)?;
            } else {
                std::fs::remove_file(&path)?;
            }
            tmp_removed += 1;
        }
        sync_dir(&self.tmp)?;
        let mut orphans = 0;
        for fan in std::fs::read_dir(&self.blobs)? {
            let fan = fan?;
            let prefix = fan.file_name().to_string_lossy().into_owned();
            if !fan.file_type()?.is_dir() {
                if old(&fan)? {
                    std::fs::remove_file(fan.path())?;
                    orphans += 1;
                }
                continue;
            }
            let mut changed = false;
            for blob in std::fs::read_dir(fan.path())? {
                let blob = blob?;
                let digest = format!("{prefix}{}", blob.file_name().to_string_lossy());
                if !referenced.contains(&digest) && old(&blob)? {
                    std::fs::remove_file(blob.path())?;
                    orphans += 1;
                    changed = true;
                }
            }
            if changed {
                sync_dir(&fan.path())?;
            }
        }
        Ok((tmp_removed, orphans))
    }

    /// Every stored blob's digest (from its path), for integrity checks.
    pub fn list(&self) -> io::Result<Vec<(Sha256Hex, PathBuf)>> {
        let mut out = Vec::new();
        for fan in std::fs::read_dir(&self.blobs)? {
            let fan = fan?;
            if !fan.file_type()?.is_dir() {
                continue;
            }
            let prefix = fan.file_name().to_string_lossy().into_owned();
            for blob in std::fs::read_dir(fan.path())? {
                let blob = blob?;
                let name = format!("{prefix}{}", blob.file_name().to_string_lossy());
                if let Some(d) = Sha256Hex::parse(&name) {
                    out.push((d, blob.path()));
                }
            }
        }
        Ok(out)
    }
}

/// `root/ab/cdef…`: the two-hex-digit fan-out of a digest under `root`.
fn fan_out(root: &Path, digest: &Sha256Hex) -> PathBuf {
    let s = digest.as_str();
    root.join(&s[..2]).join(&s[2..])
}

/// Where the blob with this digest lives under a directory laid out like a data directory
/// (`dir/blobs/sha256/ab/cdef…`; a backup uses the same layout).
pub fn blob_path(dir: &Path, digest: &Sha256Hex) -> PathBuf {
    fan_out(&dir.join("blobs").join("sha256"), digest)
}

/// The sha256 and length of a file, read in 64 KiB chunks (for blobs of any size).
pub fn hash_file(path: &Path) -> io::Result<(Sha256Hex, u64)> {
    use std::io::Read;
    let mut file = std::fs::File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 64 * 1024];
    let mut len = 0u64;
    loop {
        let n = file.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
        len += n as u64;
    }
    Ok((Sha256Hex(hex::encode(hasher.finalize())), len))
}

/// fsync of a directory, so that a rename or unlink in it survives a crash.
pub fn sync_dir(dir: &Path) -> io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}

/// An upload being streamed into a temp file or object while its sha256 is computed.
#[derive(Debug)]
pub struct Upload {
    sink: Sink,
    hasher: Sha256,
    len: u64,
    persisted: bool,
}

#[derive(Debug)]
enum Sink {
    File {
        file: Option<tokio::fs::File>,
        path: PathBuf,
    },
    #[cfg(feature = "s3")]
    S3(s3::S3Upload),
}

impl Upload {
    pub async fn write(&mut self, chunk: &[u8]) -> Result<(), StoreError> {
        self.hasher.update(chunk);
        self.len += chunk.len() as u64;
        match &mut self.sink {
            Sink::File { file: Some(f), .. } => Ok(f.write_all(chunk).await?),
            Sink::File { file: None, .. } => {
                Err(io::Error::other("upload already finished").into())
            }
            #[cfg(feature = "s3")]
            Sink::S3(u) => u.write(chunk).await.map_err(|e| u.unavailable(e)),
        }
    }

    pub fn len(&self) -> u64 {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The digest of everything written so far.
    pub fn digest(&self) -> Sha256Hex {
        Sha256Hex(hex::encode(self.hasher.clone().finalize()))
    }

    /// Makes the upload durable and moves it to its content address: on the file system
    /// fsync, rename, fsync of the directory; on S3 completing the multipart upload, then
    /// a copy to the blob's key and a delete of the temp object. If the blob already
    /// exists (a concurrent upload of the same bytes, maybe on another replica), it is
    /// replaced with identical content, which is harmless.
    pub async fn persist(mut self, store: &BlobStore) -> Result<Sha256Hex, StoreError> {
        let digest = self.digest();
        match &mut self.sink {
            Sink::File { file, path } => {
                let file = file
                    .take()
                    .ok_or_else(|| io::Error::other("upload already finished"))?;
                let f = store.file().ok_or_else(|| {
                    io::Error::other("a file upload on a store that is not a file store")
                })?;
                f.persist(file, path.clone(), &digest).await?;
            }
            #[cfg(feature = "s3")]
            Sink::S3(u) => u.persist(&digest).await.map_err(|e| u.unavailable(e))?,
        }
        self.persisted = true;
        Ok(digest)
    }
}

impl Drop for Upload {
    fn drop(&mut self) {
        if self.persisted {
            return;
        }
        // Best effort: the sweep removes whatever a crash or a failed removal leaves.
        match &mut self.sink {
            Sink::File { path, .. } => {
                let _ = std::fs::remove_file(path);
            }
            #[cfg(feature = "s3")]
            Sink::S3(u) => u.abort_in_background(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn upload_persist_and_sweep() {
        let dir = tempfile::tempdir().unwrap();
        let spec = BlobStoreSpec::File(dir.path().to_path_buf());
        let store = BlobStore::connect(&spec, Duration::ZERO).await.unwrap();
        let file = store.file().unwrap();
        let mut up = store.begin_upload().await.unwrap();
        up.write(b"hello ").await.unwrap();
        up.write(b"world").await.unwrap();
        let digest = up.persist(&store).await.unwrap();
        assert_eq!(digest, Sha256Hex::of(b"hello world"));
        assert_eq!(store.read(&digest).await.unwrap().as_ref(), b"hello world");
        assert_eq!(std::fs::read_dir(file.tmp_dir()).unwrap().count(), 0);

        // A dropped upload leaves no temp file; a stray one and an orphan blob are swept.
        let mut dropped = store.begin_upload().await.unwrap();
        dropped.write(b"partial").await.unwrap();
        drop(dropped);
        assert_eq!(std::fs::read_dir(file.tmp_dir()).unwrap().count(), 0);
        std::fs::write(file.tmp_dir().join("stray.part"), b"x").unwrap();
        let mut orphan = store.begin_upload().await.unwrap();
        orphan.write(b"orphan").await.unwrap();
        let orphan = orphan.persist(&store).await.unwrap();
        let referenced: HashSet<String> = [digest.to_string()].into();
        assert_eq!(store.sweep(&referenced).await.unwrap(), (1, 1));
        assert!(!file.path_of(&orphan).exists());
        assert!(file.path_of(&digest).exists());
        assert_eq!(file.list().unwrap().len(), 1);
        assert_eq!(
            hash_file(&file.path_of(&digest)).unwrap(),
            (Sha256Hex::of(b"hello world"), 11)
        );
    }

    #[tokio::test]
    async fn the_sweep_keeps_what_is_younger_than_the_grace() {
        let dir = tempfile::tempdir().unwrap();
        let spec = BlobStoreSpec::File(dir.path().to_path_buf());
        let store = BlobStore::connect(&spec, Duration::from_secs(3600))
            .await
            .unwrap();
        let mut orphan = store.begin_upload().await.unwrap();
        orphan.write(b"orphan").await.unwrap();
        let orphan = orphan.persist(&store).await.unwrap();
        std::fs::write(store.file().unwrap().tmp_dir().join("fresh.part"), b"x").unwrap();
        assert_eq!(store.sweep(&HashSet::new()).await.unwrap(), (0, 0));
        assert!(store.file().unwrap().path_of(&orphan).exists());
    }

    #[test]
    fn blob_store_specs() {
        assert_eq!(
            BlobStoreSpec::parse("file:///srv/reg"),
            Ok(BlobStoreSpec::File("/srv/reg".into()))
        );
        assert_eq!(
            BlobStoreSpec::parse("s3://models/prod/reg/"),
            Ok(BlobStoreSpec::S3 {
                bucket: "models".into(),
                prefix: "prod/reg".into(),
                options: Vec::new(),
            })
        );
        assert_eq!(
            BlobStoreSpec::parse("s3://models").unwrap().to_string(),
            "s3://models"
        );
        let e = BlobStoreSpec::parse("gs://models/x").unwrap_err();
        assert!(e.contains("unknown scheme \"gs\""), "{e}");
        assert!(BlobStoreSpec::parse("s3://Bad_Bucket/x").is_err());
        assert!(BlobStoreSpec::parse("file://").is_err());
    }

    #[test]
    fn digest_parsing_rejects_traversal_and_case() {
        assert!(Sha256Hex::parse("../../etc/passwd").is_none());
        assert!(Sha256Hex::parse(&"A".repeat(64)).is_none());
        assert!(Sha256Hex::parse(&"a".repeat(63)).is_none());
        assert!(Sha256Hex::parse(&"a".repeat(64)).is_some());
    }
}
