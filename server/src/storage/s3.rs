//! The S3 blob store (`--blob-store s3://BUCKET/PREFIX`): object_store's S3 client, its
//! requests sent by hyper with rustls on ring (see [`RustlsConnector`]).

use std::collections::HashSet;
use std::sync::Arc;
use std::time::Duration;

use axum::body::Bytes;
use futures_util::StreamExt;
use futures_util::stream::BoxStream;
use http_body_util::BodyExt;
use object_store::aws::{AmazonS3, AmazonS3Builder};
use object_store::client::{
    HttpClient, HttpConnector, HttpError, HttpErrorKind, HttpRequest, HttpRequestBody,
    HttpResponse, HttpResponseBody, HttpService,
};
use object_store::path::Path;
use object_store::{
    ClientConfigKey, ClientOptions, GetOptions, GetRange, ObjectStore, ObjectStoreExt, RetryConfig,
    WriteMultipart,
};

use super::{Sha256Hex, older_than};

/// Part size of multipart uploads (S3's minimum for every part but the last).
const PART_BYTES: usize = 5 * 1024 * 1024;
/// Parts in flight at once per upload.
const PARTS_IN_FLIGHT: usize = 2;
/// Bounds of one request to the store: a store that hangs fails the request (503)
/// instead of holding the upload, and an unreachable endpoint fails start-up quickly.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);
const REQUEST_TIMEOUT: Duration = Duration::from_secs(30);
/// Retries of a failed request (object_store's default retries for up to 3 minutes,
/// longer than any client waits for an upload's answer).
const MAX_RETRIES: usize = 2;
const RETRY_TIMEOUT: Duration = Duration::from_secs(10);

type Error = object_store::Error;

#[derive(Debug)]
pub(super) struct S3Store {
    store: Arc<AmazonS3>,
    /// `s3://BUCKET/PREFIX`, for error messages.
    name: String,
    prefix: String,
}

impl S3Store {
    /// The client for `bucket` from the AWS_* environment (endpoint, region, credentials,
    /// AWS_ALLOW_HTTP). Nothing is sent yet: [`S3Store::check`] does that.
    pub(super) fn new(
        bucket: &str,
        prefix: &str,
        options: &[(String, String)],
    ) -> Result<Self, Error> {
        let retry = RetryConfig {
            max_retries: MAX_RETRIES,
            retry_timeout: RETRY_TIMEOUT,
            ..RetryConfig::default()
        };
        let mut builder = AmazonS3Builder::from_env();
        for (key, value) in options {
            builder = builder.with_config(key.parse()?, value);
        }
        let store = builder
            .with_bucket_name(bucket)
            .with_retry(retry)
            .with_http_connector(RustlsConnector)
            .build()?;
        let name = match prefix {
            "" => format!("s3://{bucket}"),
            p => format!("s3://{bucket}/{p}"),
        };
        Ok(S3Store {
            store: Arc::new(store),
            name,
            prefix: prefix.to_string(),
        })
    }

    fn key(&self, rest: &str) -> Path {
        match self.prefix.as_str() {
            "" => Path::from(rest),
            p => Path::from(format!("{p}/{rest}")),
        }
    }

    fn blob_key(&self, digest: &Sha256Hex) -> Path {
        self.clone_keys().blob_key(digest)
    }

    /// One listing request under the prefix: fails on a missing bucket, refused
    /// credentials or an unreachable endpoint (a HEAD of a missing key would not tell a
    /// missing bucket from a missing object).
    pub(super) async fn check(&self) -> Result<(), Error> {
        let prefix = (!self.prefix.is_empty()).then(|| Path::from(self.prefix.as_str()));
        self.store.list_with_delimiter(prefix.as_ref()).await?;
        Ok(())
    }

    pub(super) async fn begin(&self, name: &str) -> Result<S3Upload, Error> {
        let tmp = self.key(&format!("tmp/{name}"));
        let upload = self.store.put_multipart(&tmp).await?;
        Ok(S3Upload {
            store: self.store.clone(),
            name: self.name.clone(),
            blob_root: self.clone_keys(),
            tmp,
            writer: Some(WriteMultipart::new_with_chunk_size(upload, PART_BYTES)),
        })
    }

    fn clone_keys(&self) -> Keys {
        Keys {
            prefix: self.prefix.clone(),
        }
    }

    pub(super) async fn read(&self, digest: &Sha256Hex) -> Result<Bytes, Error> {
        self.store.get(&self.blob_key(digest)).await?.bytes().await
    }

    /// The object's bytes `range` as a stream of the response's chunks.
    pub(super) async fn read_stream(
        &self,
        digest: &Sha256Hex,
        range: std::ops::Range<u64>,
    ) -> Result<BoxStream<'static, Result<Bytes, Error>>, Error> {
        let options = GetOptions {
            range: Some(GetRange::Bounded(range)),
            ..GetOptions::default()
        };
        Ok(self
            .store
            .get_opts(&self.blob_key(digest), options)
            .await?
            .into_stream())
    }

    /// Lists everything under the prefix; deletes temp objects and unreferenced blobs
    /// older than `grace`. Incomplete multipart uploads (a replica that died mid-upload)
    /// are not listed by object_store: the bucket's AbortIncompleteMultipartUpload
    /// lifecycle rule removes them (docs/registry.md).
    pub(super) async fn sweep(
        &self,
        referenced: &HashSet<String>,
        grace: Duration,
    ) -> Result<(usize, usize), Error> {
        let root = (!self.prefix.is_empty()).then(|| Path::from(self.prefix.as_str()));
        // Path drops trailing slashes: add them, so `tmp` never matches `tmpfoo`.
        let tmp_prefix = format!("{}/", self.key("tmp"));
        let blob_prefix = format!("{}/", self.key("blobs/sha256"));
        let mut listing = self.store.list(root.as_ref());
        let (mut tmp, mut orphans) = (0, 0);
        while let Some(meta) = listing.next().await {
            let meta = meta?;
            if !older_than(meta.last_modified.into(), grace) {
                continue;
            }
            let key = meta.location.to_string();
            if key.starts_with(&tmp_prefix) {
                self.store.delete(&meta.location).await?;
                tmp += 1;
            } else if let Some(rest) = key.strip_prefix(&blob_prefix) {
                let digest = rest.replace('/', "");
                if !referenced.contains(&digest) {
                    self.store.delete(&meta.location).await?;
                    orphans += 1;
                }
            }
        }
        Ok((tmp, orphans))
    }
}

/// The key layout, for an upload to find its blob's key.
#[derive(Debug, Clone)]
struct Keys {
    prefix: String,
}

impl Keys {
    fn blob_key(&self, digest: &Sha256Hex) -> Path {
        let s = digest.as_str();
        let rest = format!("blobs/sha256/{}/{}", &s[..2], &s[2..]);
        match self.prefix.as_str() {
            "" => Path::from(rest),
            p => Path::from(format!("{p}/{rest}")),
        }
    }
}

/// A multipart upload to a temp key.
#[derive(Debug)]
pub(super) struct S3Upload {
    store: Arc<AmazonS3>,
    name: String,
    blob_root: Keys,
    tmp: Path,
    writer: Option<WriteMultipart>,
}

impl S3Upload {
    pub(super) fn unavailable(&self, e: impl std::fmt::Display) -> super::StoreError {
        super::StoreError::Unavailable {
            store: self.name.clone(),
            detail: e.to_string(),
        }
    }

    pub(super) async fn write(&mut self, chunk: &[u8]) -> Result<(), Error> {
        let writer = self.writer.as_mut().ok_or_else(finished)?;
        // Back-pressure: at most PARTS_IN_FLIGHT parts buffered beyond the current one;
        // a failed part surfaces here, mid-upload.
        writer.wait_for_capacity(PARTS_IN_FLIGHT).await?;
        writer.write(chunk);
        Ok(())
    }

    /// Completes the multipart upload, copies it to the blob's key and deletes the temp
    /// object. A plain copy rather than copy-if-not-exists (which S3 supports only with
    /// conditional-write configuration): the key is the content's digest, so overwriting
    /// a concurrent identical upload changes nothing.
    pub(super) async fn persist(&mut self, digest: &Sha256Hex) -> Result<(), Error> {
        let writer = self.writer.take().ok_or_else(finished)?;
        writer.finish().await?;
        let target = self.blob_root.blob_key(digest);
        let copied = match self.store.head(&target).await {
            Ok(_) => Ok(()),
            Err(Error::NotFound { .. }) => self.store.copy(&self.tmp, &target).await,
            Err(e) => Err(e),
        };
        // The temp object goes either way; if this delete fails the sweep removes it.
        let removed = self.store.delete(&self.tmp).await;
        copied?;
        if let Err(e) = removed {
            tracing::warn!(key = %self.tmp, error = %e, "could not remove a temp upload");
        }
        Ok(())
    }

    /// Aborts an unfinished upload (drop of a refused or failed upload), or removes a
    /// completed temp object, without blocking the dropping task.
    pub(super) fn abort_in_background(&mut self) {
        let Ok(runtime) = tokio::runtime::Handle::try_current() else {
            return;
        };
        let writer = self.writer.take();
        let (store, tmp) = (self.store.clone(), self.tmp.clone());
        runtime.spawn(async move {
            let done = match writer {
                Some(w) => w.abort().await,
                None => store.delete(&tmp).await,
            };
            if let Err(e) = done {
                tracing::debug!(key = %tmp, error = %e, "aborting a temp upload failed");
            }
        });
    }
}

fn finished() -> Error {
    Error::Generic {
        store: "S3",
        source: "upload already finished".into(),
    }
}

/// object_store's [`HttpConnector`] on hyper with rustls on ring: object_store's own
/// (reqwest's rustls) would build aws-lc-sys, a C library of several minutes' build.
/// Plain `http://` endpoints only with AWS_ALLOW_HTTP=true.
#[derive(Debug)]
struct RustlsConnector;

impl HttpConnector for RustlsConnector {
    fn connect(&self, options: &ClientOptions) -> object_store::Result<HttpClient> {
        let allow_http = options
            .get_config_value(&ClientConfigKey::AllowHttp)
            .is_some_and(|v| v == "true");
        // ring's provider is deprecated for lacking post-quantum key exchange; it is the
        // one that needs no C build beyond ring's own (aws-lc-rs is the 5-minute one).
        #[allow(deprecated)]
        let provider = rustls::crypto::ring::default_provider();
        let builder = hyper_rustls::HttpsConnectorBuilder::new()
            .with_provider_and_webpki_roots(provider)
            .map_err(|e| Error::Generic {
                store: "S3",
                source: Box::new(e),
            })?;
        let builder = if allow_http {
            builder.https_or_http()
        } else {
            builder.https_only()
        };
        let mut http = hyper_util::client::legacy::connect::HttpConnector::new();
        http.enforce_http(false);
        http.set_connect_timeout(Some(CONNECT_TIMEOUT));
        let connector = builder.enable_http1().wrap_connector(http);
        let client =
            hyper_util::client::legacy::Client::builder(hyper_util::rt::TokioExecutor::new())
                .build(connector);
        Ok(HttpClient::new(HyperService { client }))
    }
}

type HyperClient = hyper_util::client::legacy::Client<
    hyper_rustls::HttpsConnector<hyper_util::client::legacy::connect::HttpConnector>,
    HttpRequestBody,
>;

#[derive(Debug)]
struct HyperService {
    client: HyperClient,
}

#[async_trait::async_trait]
impl HttpService for HyperService {
    async fn call(&self, req: HttpRequest) -> Result<HttpResponse, HttpError> {
        let response = tokio::time::timeout(REQUEST_TIMEOUT, self.client.request(req))
            .await
            .map_err(|e| HttpError::new(HttpErrorKind::Timeout, e))?
            .map_err(|e| {
                let kind = if e.is_connect() {
                    HttpErrorKind::Connect
                } else {
                    HttpErrorKind::Request
                };
                HttpError::new(kind, e)
            })?;
        let (parts, body) = response.into_parts();
        let body = body.map_err(|e| HttpError::new(HttpErrorKind::Interrupted, e));
        Ok(HttpResponse::from_parts(parts, HttpResponseBody::new(body)))
    }
}
