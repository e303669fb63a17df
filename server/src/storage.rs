//! Content-addressed blob storage under the data directory.
//!
//! Layout: `DIR/blobs/sha256/ab/cdef…` (the first two hex digits as a fan-out directory)
//! and `DIR/tmp/` for uploads in progress. Durability order for a new blob: write the temp
//! file, fsync it, rename it into place, fsync the target directory — and only then does
//! the caller insert the database row. A crash at any point leaves either a temp file or an
//! unreferenced blob, both removed by [`BlobStore::sweep`] at start-up.

use std::collections::HashSet;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;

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

/// The blob store rooted at the data directory.
#[derive(Debug)]
pub struct BlobStore {
    blobs: PathBuf,
    tmp: PathBuf,
    next_tmp: AtomicU64,
}

impl BlobStore {
    /// Creates `DIR/blobs/sha256` and `DIR/tmp` if missing.
    pub fn open(data_dir: &Path) -> io::Result<Self> {
        let blobs = data_dir.join("blobs").join("sha256");
        let tmp = data_dir.join("tmp");
        std::fs::create_dir_all(&blobs)?;
        std::fs::create_dir_all(&tmp)?;
        Ok(BlobStore {
            blobs,
            tmp,
            next_tmp: AtomicU64::new(0),
        })
    }

    pub fn tmp_dir(&self) -> &Path {
        &self.tmp
    }

    /// Where the blob with this digest lives.
    pub fn path_of(&self, digest: &Sha256Hex) -> PathBuf {
        fan_out(&self.blobs, digest)
    }

    /// Starts an upload: a new temp file, removed on drop unless persisted.
    pub async fn begin_upload(&self) -> io::Result<Upload> {
        let n = self.next_tmp.fetch_add(1, Ordering::Relaxed);
        let path = self
            .tmp
            .join(format!("upload-{}-{n}.part", std::process::id()));
        let file = tokio::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .await?;
        Ok(Upload {
            file: Some(file),
            path,
            hasher: Sha256::new(),
            len: 0,
            persisted: false,
        })
    }

    /// Reads a whole blob.
    pub async fn read(&self, digest: &Sha256Hex) -> io::Result<Vec<u8>> {
        tokio::fs::read(self.path_of(digest)).await
    }

    /// Start-up sweep: removes everything in `tmp/` and every blob whose digest is not in
    /// `referenced` (an upload that crashed between rename and database insert). Returns
    /// (temp files removed, orphan blobs removed).
    pub fn sweep(&self, referenced: &HashSet<String>) -> io::Result<(usize, usize)> {
        let mut tmp_removed = 0;
        for entry in std::fs::read_dir(&self.tmp)? {
            let entry = entry?;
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
                std::fs::remove_file(fan.path())?;
                orphans += 1;
                continue;
            }
            let mut changed = false;
            for blob in std::fs::read_dir(fan.path())? {
                let blob = blob?;
                let digest = format!("{prefix}{}", blob.file_name().to_string_lossy());
                if !referenced.contains(&digest) {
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

/// An upload being streamed into a temp file while its sha256 is computed.
#[derive(Debug)]
pub struct Upload {
    file: Option<tokio::fs::File>,
    path: PathBuf,
    hasher: Sha256,
    len: u64,
    persisted: bool,
}

impl Upload {
    pub async fn write(&mut self, chunk: &[u8]) -> io::Result<()> {
        self.hasher.update(chunk);
        self.len += chunk.len() as u64;
        match self.file.as_mut() {
            Some(f) => f.write_all(chunk).await,
            None => Err(io::Error::other("upload already finished")),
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

    /// fsyncs the temp file, renames it to its content address and fsyncs the directory.
    /// If the blob already exists (a concurrent upload of the same bytes), the rename
    /// replaces it with identical content, which is harmless.
    pub async fn persist(mut self, store: &BlobStore) -> io::Result<Sha256Hex> {
        let digest = self.digest();
        let mut file = self
            .file
            .take()
            .ok_or_else(|| io::Error::other("upload already finished"))?;
        file.flush().await?;
        file.sync_all().await?;
        drop(file);
        let target = store.path_of(&digest);
        let src = self.path.clone();
        let blobs_root = store.blobs.clone();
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
        .map_err(io::Error::other)??;
        self.persisted = true;
        Ok(digest)
    }
}

impl Drop for Upload {
    fn drop(&mut self) {
        if !self.persisted {
            // Best effort: start-up sweeps whatever a crash leaves behind anyway.
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn upload_persist_and_sweep() {
        let dir = tempfile::tempdir().unwrap();
        let store = BlobStore::open(dir.path()).unwrap();
        let mut up = store.begin_upload().await.unwrap();
        up.write(b"hello ").await.unwrap();
        up.write(b"world").await.unwrap();
        let digest = up.persist(&store).await.unwrap();
        assert_eq!(digest, Sha256Hex::of(b"hello world"));
        assert_eq!(store.read(&digest).await.unwrap(), b"hello world");
        assert_eq!(std::fs::read_dir(store.tmp_dir()).unwrap().count(), 0);

        // A dropped upload leaves no temp file; a stray one and an orphan blob are swept.
        let mut dropped = store.begin_upload().await.unwrap();
        dropped.write(b"partial").await.unwrap();
        drop(dropped);
        assert_eq!(std::fs::read_dir(store.tmp_dir()).unwrap().count(), 0);
        std::fs::write(store.tmp_dir().join("stray.part"), b"x").unwrap();
        let mut orphan = store.begin_upload().await.unwrap();
        orphan.write(b"orphan").await.unwrap();
        let orphan = orphan.persist(&store).await.unwrap();
        let referenced: HashSet<String> = [digest.to_string()].into();
        assert_eq!(store.sweep(&referenced).unwrap(), (1, 1));
        assert!(!store.path_of(&orphan).exists());
        assert!(store.path_of(&digest).exists());
        assert_eq!(store.list().unwrap().len(), 1);
        assert_eq!(
            hash_file(&store.path_of(&digest)).unwrap(),
            (Sha256Hex::of(b"hello world"), 11)
        );
    }

    #[test]
    fn digest_parsing_rejects_traversal_and_case() {
        assert!(Sha256Hex::parse("../../etc/passwd").is_none());
        assert!(Sha256Hex::parse(&"A".repeat(64)).is_none());
        assert!(Sha256Hex::parse(&"a".repeat(63)).is_none());
        assert!(Sha256Hex::parse(&"a".repeat(64)).is_some());
    }
}
