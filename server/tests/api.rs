//! The JSON API end to end over real HTTP: uploads, validation, listing, downloads, auth,
//! runs, and problem+json for every error.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use common::model_bytes;
use reqwest::Method;
use serde_json::{Value, json};
use transam_testkit::raw::{join, split};
use transam_testkit::registry::TestRegistry;

fn assert_problem(status: u16, body: &Value, want_status: u16, type_suffix: &str) {
    assert_eq!(status, want_status, "body: {body}");
    assert_eq!(body["status"], want_status, "body: {body}");
    let t = body["type"].as_str().unwrap_or_default();
    assert_eq!(
        t,
        format!("urn:transam:problem:{type_suffix}"),
        "body: {body}"
    );
    assert!(
        !body["detail"].as_str().unwrap_or_default().is_empty(),
        "body: {body}"
    );
}

#[tokio::test]
async fn upload_is_content_addressed_and_idempotent() {
    let reg = TestRegistry::start().await;
    let bytes = model_bytes(1, -0.3, 8, &[16, 16], 2);
    let digest = transam_registry::storage::Sha256Hex::of(&bytes).to_string();
    let r = reg
        .upload(bytes.clone(), "cell=line-1&description=first&tags=sim,k1")
        .await;
    assert_eq!(r.status(), 201);
    assert_eq!(
        r.headers()["location"].to_str().unwrap(),
        format!("/api/v1/models/{digest}")
    );
    let m: Value = r.json().await.unwrap();
    assert_eq!(m["digest"], digest);
    assert_eq!(m["driver"], "sim");
    assert_eq!(m["phi"], -0.3);
    assert_eq!(m["state_dim"], 8);
    assert_eq!(m["action_dim"], 3);
    assert_eq!(m["hidden"], json!([16, 16]));
    assert_eq!(m["ensemble_size"], 2);
    assert_eq!(m["tags"], json!(["k1", "sim"]));
    assert_eq!(m["uploaded_by"], "line-1");
    assert_eq!(m["size_bytes"], bytes.len());

    // Same bytes again (even with another description): 200, same version, one blob.
    let r = reg
        .upload(bytes.clone(), "cell=line-1&description=second")
        .await;
    assert_eq!(r.status(), 200);
    let again: Value = r.json().await.unwrap();
    assert_eq!(again["digest"], digest);
    assert_eq!(again["cell"], "line-1");
    assert_eq!(reg.stored_files(), (1, 0));
    let (s, page) = reg.get_json("/api/v1/models", &reg.cell).await;
    assert_eq!(s, 200);
    assert_eq!(page["models"].as_array().unwrap().len(), 1);
}

#[tokio::test]
async fn list_filters_and_keyset_pagination() {
    let reg = TestRegistry::start().await;
    let phis = [-0.9, -0.6, -0.3, 0.0, 0.3, 0.6, 0.9];
    for (i, phi) in phis.iter().enumerate() {
        let tags = if *phi < 0.0 { "neg" } else { "pos" };
        let cell = if i % 2 == 0 { "line-a" } else { "line-b" };
        // The admin uploads for both lines.
        let r = reg
            .upload_with(
                &reg.admin,
                model_bytes(i as u64, *phi, 8, &[8], 1 + i % 2),
                &format!("cell={cell}&tags={tags}"),
            )
            .await;
        assert_eq!(r.status(), 201);
    }
    // A model with another state dimension.
    assert_eq!(
        reg.upload_with(&reg.admin, model_bytes(99, 0.0, 4, &[8], 1), "cell=line-c")
            .await
            .status(),
        201
    );

    let phis_of = |page: &Value| -> Vec<f64> {
        page["models"]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| m["phi"].as_f64().unwrap())
            .collect()
    };
    let (_, p) = reg
        .get_json(
            "/api/v1/models?phi_min=-0.35&phi_max=0.35&state_dim=8",
            &reg.cell,
        )
        .await;
    assert_eq!(phis_of(&p), vec![0.3, 0.0, -0.3]);
    let (_, p) = reg.get_json("/api/v1/models?tag=neg", &reg.cell).await;
    assert_eq!(phis_of(&p), vec![-0.3, -0.6, -0.9]);
    let (_, p) = reg
        .get_json("/api/v1/models?cell=line-b&ensemble_size=2", &reg.cell)
        .await;
    assert_eq!(phis_of(&p), vec![0.6, 0.0, -0.6]);
    let (_, p) = reg.get_json("/api/v1/models?state_dim=4", &reg.cell).await;
    assert_eq!(p["models"][0]["cell"], "line-c");
    let (_, p) = reg.get_json("/api/v1/models?driver=ur5", &reg.cell).await;
    assert!(p["models"].as_array().unwrap().is_empty());

    // Pages of 3 cover all 8 models exactly once.
    let mut seen = Vec::new();
    let mut path = "/api/v1/models?limit=3".to_string();
    loop {
        let (s, p) = reg.get_json(&path, &reg.cell).await;
        assert_eq!(s, 200);
        for m in p["models"].as_array().unwrap() {
            seen.push(m["digest"].as_str().unwrap().to_string());
        }
        match p["next_page_token"].as_str() {
            Some(t) => path = format!("/api/v1/models?limit=3&page_token={t}"),
            None => break,
        }
    }
    assert_eq!(seen.len(), 8);
    let mut dedup = seen.clone();
    dedup.sort();
    dedup.dedup();
    assert_eq!(dedup.len(), 8);

    // Bad query parameters: unknown, wrong type, out of range, forged token.
    let cases = [
        ("colour=red", "query"),
        ("phi_min=abc", "query"),
        ("tag=%3Cscript%3E", "tag"),
    ];
    reg.assert_listing_refuses("/api/v1/models", &reg.cell, &cases)
        .await;
}

/// `GET url` with the cell's token and at most one extra header.
async fn cell_get(
    reg: &TestRegistry,
    url: &str,
    header: Option<(&str, &str)>,
) -> reqwest::Response {
    let mut request = reg.http.get(url).bearer_auth(&reg.cell);
    if let Some((name, value)) = header {
        request = request.header(name, value);
    }
    request.send().await.unwrap()
}

#[tokio::test]
async fn download_etag_range_and_digest_headers() {
    let reg = TestRegistry::start().await;
    let bytes = model_bytes(5, 0.6, 8, &[32, 32], 3);
    let digest = reg.upload_model(bytes.clone(), "cell=line-1").await;
    let url = reg.url(&format!("/api/v1/models/{digest}/download"));

    let r = cell_get(&reg, &url, None).await;
    assert_eq!(r.status(), 200);
    let h = r.headers().clone();
    assert_eq!(h["etag"].to_str().unwrap(), format!("\"{digest}\""));
    assert_eq!(
        h["content-length"].to_str().unwrap(),
        bytes.len().to_string()
    );
    assert_eq!(h["x-content-sha256"].to_str().unwrap(), digest);
    use base64::Engine;
    let b64 = base64::engine::general_purpose::STANDARD.encode(hex::decode(&digest).unwrap());
    assert_eq!(
        h["repr-digest"].to_str().unwrap(),
        format!("sha-256=:{b64}:")
    );
    assert_eq!(r.bytes().await.unwrap().as_ref(), bytes.as_slice());

    let r = cell_get(
        &reg,
        &url,
        Some(("if-none-match", &format!("\"{digest}\""))),
    )
    .await;
    assert_eq!(r.status(), 304);
    assert!(r.bytes().await.unwrap().is_empty());

    let r = cell_get(&reg, &url, Some(("range", "bytes=8-99"))).await;
    assert_eq!(r.status(), 206);
    assert_eq!(
        r.headers()["content-range"].to_str().unwrap(),
        format!("bytes 8-99/{}", bytes.len())
    );
    assert_eq!(r.bytes().await.unwrap().as_ref(), &bytes[8..100]);
    let r = cell_get(&reg, &url, Some(("range", "bytes=-16"))).await;
    assert_eq!(r.status(), 206);
    assert_eq!(
        r.bytes().await.unwrap().as_ref(),
        &bytes[bytes.len() - 16..]
    );

    for bad in [
        format!("bytes={}-", bytes.len()),
        "bytes=9-3".into(),
        "bytes=0-1,5-6".into(),
    ] {
        let r = cell_get(&reg, &url, Some(("range", &bad))).await;
        assert_eq!(r.status(), 416, "{bad}");
        assert_eq!(
            r.headers()["content-range"].to_str().unwrap(),
            format!("bytes */{}", bytes.len())
        );
        assert_eq!(r.headers()["content-type"], "application/problem+json");
    }

    // A range in another unit is ignored (RFC 9110 §14.2): the whole file; the unit's
    // name is case-insensitive.
    for other in ["lines=1-2", "cA", ""] {
        let r = cell_get(&reg, &url, Some(("range", other))).await;
        assert_eq!(r.status(), 200, "{other:?}");
        assert_eq!(r.bytes().await.unwrap().as_ref(), &bytes[..], "{other:?}");
    }
    let r = cell_get(&reg, &url, Some(("range", "BYTES=0-3"))).await;
    assert_eq!(r.status(), 206);

    // By alias, after PATCH.
    let (s, p) = reg
        .send_json(
            Method::PATCH,
            &format!("/api/v1/models/{digest}"),
            &reg.writer,
            &json!({"aliases": ["sim-phi-0-6"], "description": "best at +0.6", "tags": ["good"]}),
        )
        .await;
    assert_eq!(s, 200, "{p}");
    assert_eq!(p["aliases"], json!(["sim-phi-0-6"]));
    assert_eq!(p["description"], "best at +0.6");
    let r = cell_get(&reg, &reg.url("/api/v1/models/sim-phi-0-6/download"), None).await;
    assert_eq!(r.status(), 200);
    assert_eq!(r.bytes().await.unwrap().as_ref(), bytes.as_slice());
    // Immutable fields cannot be patched.
    let (s, b) = reg
        .send_json(
            Method::PATCH,
            &format!("/api/v1/models/{digest}"),
            &reg.writer,
            &json!({"phi": 0.0}),
        )
        .await;
    assert_problem(s, &b, 422, "invalid-request");
}

#[tokio::test]
async fn auth_401_vs_403_and_admin_minting() {
    let reg = TestRegistry::start().await;
    let r = reg
        .http
        .get(reg.url("/api/v1/models"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 401);
    assert!(
        r.headers()["www-authenticate"]
            .to_str()
            .unwrap()
            .starts_with("Bearer")
    );
    let b: Value = r.json().await.unwrap();
    assert_problem(401, &b, 401, "unauthorized");

    let (s, b) = reg.get_json("/api/v1/models", "tam_not-a-real-token").await;
    assert_problem(s, &b, 401, "unauthorized");

    // A cell token cannot upload; a writer cannot mint tokens.
    let r = reg
        .http
        .post(reg.url("/api/v1/models?cell=x"))
        .bearer_auth(&reg.cell)
        .body(model_bytes(1, 0.0, 8, &[8], 1))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 403);
    let b: Value = r.json().await.unwrap();
    assert_problem(403, &b, 403, "insufficient-scope");
    assert!(b["detail"].as_str().unwrap().contains("models:write"));
    assert_eq!(reg.stored_files(), (0, 0));
    let (s, b) = reg.post_token(&reg.writer, "x", &["admin"]).await;
    assert_problem(s, &b, 403, "insufficient-scope");

    let (s, b) = reg.post_token(&reg.admin, "cell-9", &["models:read"]).await;
    assert_eq!(s, 201, "{b}");
    let token = b["token"].as_str().unwrap().to_string();
    let (s, _) = reg.get_json("/api/v1/models", &token).await;
    assert_eq!(s, 200);
    let (s, b) = reg.post_token(&reg.admin, "y", &["root"]).await;
    assert_problem(s, &b, 422, "invalid-field");
    assert_eq!(b["field"], "scopes");
}

/// Every strict-reader rule (and metadata/tensor disagreement, NaN) gives a 422 whose type
/// is the format module's code; nothing is stored; the server keeps serving.
#[tokio::test]
async fn malformed_model_files_are_rejected_and_nothing_is_stored() {
    let reg = TestRegistry::start().await;
    let good = model_bytes(3, 0.3, 8, &[8], 1);
    let (header, data) = split(&good);
    let hjson: Value = serde_json::from_str(&header).unwrap();
    let listing = transam_models::format::inspect(&good).unwrap();
    let first = listing.tensors[0].name.clone();
    let last = listing.tensors.last().unwrap().name.clone();
    let with = |f: &dyn Fn(&mut Value)| {
        let mut h = hjson.clone();
        f(&mut h);
        join(h.to_string().as_bytes(), &data)
    };
    let mut cases: Vec<(&str, Vec<u8>)> = vec![
        ("file_too_short", b"abc".to_vec()),
        ("header_too_large", {
            let mut b = (1u64 << 40).to_le_bytes().to_vec();
            b.extend_from_slice(b"{}");
            b
        }),
        ("header_beyond_file", {
            let mut b = 1000u64.to_le_bytes().to_vec();
            b.extend_from_slice(b"{}      ");
            b
        }),
        ("invalid_utf8", join(b"{\"\xff\":1}", &[])),
        ("header_not_object", join(b"[1,2,3] ", &[])),
        ("invalid_json", join(b"{\"a\": ", &[])),
        ("duplicate_tensor", {
            let entry = serde_json::to_string(&hjson[&first]).unwrap();
            let h = header.trim_end().strip_suffix('}').unwrap().to_string()
                + &format!(",\"{first}\":{entry}}}");
            join(h.as_bytes(), &data)
        }),
        (
            "invalid_name",
            with(&|h| {
                let e = h[&first].clone();
                h.as_object_mut().unwrap().remove(&first);
                h.as_object_mut().unwrap().insert(String::new(), e);
            }),
        ),
        (
            "dtype_not_allowed",
            with(&|h| h[&first]["dtype"] = json!("I32")),
        ),
        (
            "span_size_mismatch",
            with(&|h| h[&last]["shape"] = json!([1_000_000])),
        ),
        ("data_length_mismatch", {
            let mut d = data.clone();
            d.extend_from_slice(&[0; 4]);
            join(header.as_bytes(), &d)
        }),
        ("span_gap", {
            let mut h = hjson.clone();
            for (k, v) in h.as_object_mut().unwrap() {
                if k != "__metadata__" {
                    let o = v["data_offsets"].clone();
                    v["data_offsets"] =
                        json!([o[0].as_u64().unwrap() + 4, o[1].as_u64().unwrap() + 4]);
                }
            }
            let mut d = vec![0u8; 4];
            d.extend_from_slice(&data);
            join(h.to_string().as_bytes(), &d)
        }),
        (
            "metadata_not_string_map",
            with(&|h| h["__metadata__"]["transam.state_dim"] = json!(8)),
        ),
        (
            "unsupported_version",
            with(&|h| h["__metadata__"]["transam.format_version"] = json!("3")),
        ),
        (
            "missing_metadata_key",
            with(&|h| {
                h["__metadata__"]
                    .as_object_mut()
                    .unwrap()
                    .remove("transam.env");
            }),
        ),
        (
            "invalid_metadata_value",
            with(&|h| h["__metadata__"]["transam.env"] = json!("not json")),
        ),
        (
            "unknown_metadata_key",
            with(&|h| h["__metadata__"]["transam.colour"] = json!("red")),
        ),
        // Metadata disagreeing with the tensors.
        (
            "shape_mismatch",
            with(&|h| h["__metadata__"]["transam.state_dim"] = json!("9")),
        ),
        (
            "unknown_tensor",
            with(&|h| {
                let e = h[&first].clone();
                h.as_object_mut().unwrap().remove(&first);
                h.as_object_mut().unwrap().insert("bogus".into(), e);
            }),
        ),
        ("non_finite", {
            let mut d = data.clone();
            d[..4].copy_from_slice(&f32::NAN.to_le_bytes());
            join(header.as_bytes(), &d)
        }),
    ];
    cases.push(("non_finite", {
        let mut d = data.clone();
        let n = d.len();
        d[n - 4..].copy_from_slice(&f32::INFINITY.to_le_bytes());
        join(header.as_bytes(), &d)
    }));
    for (code, bytes) in cases {
        let r = reg.upload(bytes, "cell=line-1").await;
        let status = r.status().as_u16();
        assert_eq!(
            r.headers()["content-type"],
            "application/problem+json",
            "{code}"
        );
        let b: Value = r.json().await.unwrap();
        assert_problem(status, &b, 422, &format!("format/{code}"));
        assert_eq!(b["field"], "body");
    }
    assert_eq!(reg.stored_files(), (0, 0));
    let (_, p) = reg.get_json("/api/v1/models", &reg.cell).await;
    assert!(p["models"].as_array().unwrap().is_empty());
    let r = reg.http.get(reg.url("/health")).send().await.unwrap();
    assert_eq!(r.status(), 200);
    // And a good file still goes in.
    assert_eq!(reg.upload(good, "cell=line-1").await.status(), 201);
}

#[tokio::test]
async fn body_limit_gives_413_problem() {
    let reg = TestRegistry::start_with(|c| c.max_body_bytes = 4096).await;
    let big = model_bytes(1, 0.0, 8, &[64], 1);
    assert!(big.len() > 4096);
    let r = reg.upload(big.clone(), "cell=line-1").await;
    assert_eq!(r.status(), 413);
    let b: Value = r.json().await.unwrap();
    assert_problem(413, &b, 413, "payload-too-large");
    // Chunked (no Content-Length): cut off while streaming.
    let (status, _) = raw_chunked_upload(&reg, &big).await;
    assert_eq!(status, 413);
    // A JSON body over the limit.
    let (s, b) = reg
        .post("/api/v1/runs", &reg.cell, &json!({"pad": "x".repeat(5000)}))
        .await;
    assert_problem(s, &b, 413, "payload-too-large");
    assert_eq!(reg.stored_files(), (0, 0));
    assert_eq!(
        reg.http
            .get(reg.url("/health"))
            .send()
            .await
            .unwrap()
            .status(),
        200
    );
}

/// Sends an upload with `Transfer-Encoding: chunked` over a raw socket; returns the status
/// and the raw response.
async fn raw_chunked_upload(reg: &TestRegistry, bytes: &[u8]) -> (u16, String) {
    use tokio::io::AsyncWriteExt;
    let mut sock = tokio::net::TcpStream::connect(reg.server.addr())
        .await
        .unwrap();
    let head = format!(
        "POST /api/v1/models?cell=line-1 HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {}\r\n\
         Content-Type: application/octet-stream\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n",
        reg.writer
    );
    sock.write_all(head.as_bytes()).await.unwrap();
    for chunk in bytes.chunks(1024) {
        let mut c = format!("{:x}\r\n", chunk.len()).into_bytes();
        c.extend_from_slice(chunk);
        c.extend_from_slice(b"\r\n");
        if sock.write_all(&c).await.is_err() {
            break; // the server may answer and close early
        }
    }
    let _ = sock.write_all(b"0\r\n\r\n").await;
    read_response(&mut sock).await
}

/// Reads a raw response to its end (the server may have closed early): the status (0 if
/// there is none) and the text.
async fn read_response(sock: &mut tokio::net::TcpStream) -> (u16, String) {
    use tokio::io::AsyncReadExt;
    let mut resp = Vec::new();
    let _ = sock.read_to_end(&mut resp).await;
    let text = String::from_utf8_lossy(&resp).to_string();
    let status = text.split(' ').nth(1).and_then(|s| s.parse().ok());
    (status.unwrap_or(0), text)
}

/// Requests a raw path (no URL normalisation by a client library).
async fn raw_get(reg: &TestRegistry, path: &str) -> (u16, String) {
    use tokio::io::AsyncWriteExt;
    let mut sock = tokio::net::TcpStream::connect(reg.server.addr())
        .await
        .unwrap();
    let req = format!(
        "GET {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {}\r\nConnection: close\r\n\r\n",
        reg.cell
    );
    sock.write_all(req.as_bytes()).await.unwrap();
    read_response(&mut sock).await
}

#[tokio::test]
async fn traversal_unknown_routes_methods_and_bad_json_are_problems() {
    let reg = TestRegistry::start().await;
    for path in [
        "/api/v1/models/..%2F..%2Fetc%2Fpasswd",
        "/api/v1/models/%2e%2e/download",
        "/api/v1/models/..",
        "/models/..%2F..%2Fregistry.db",
    ] {
        let (s, text) = raw_get(&reg, path).await;
        assert_eq!(s, 400, "{path}: {text}");
        assert!(text.contains("application/problem+json"), "{path}: {text}");
        assert!(text.contains("\"field\":\"ref\""), "{path}: {text}");
    }
    for path in [
        "/api/v1/models/../../etc/passwd",
        "/../../etc/passwd",
        "/blobs/sha256",
    ] {
        let (s, text) = raw_get(&reg, path).await;
        assert!(s == 404 || s == 400, "{path}: {text}");
        assert!(text.contains("application/problem+json"), "{path}: {text}");
    }
    let (s, b) = reg.get_json("/api/v1/nothing-here", &reg.cell).await;
    assert_problem(s, &b, 404, "route-not-found");
    let (s, b) = reg
        .send_json(Method::DELETE, "/api/v1/models", &reg.admin, &json!({}))
        .await;
    assert_problem(s, &b, 405, "method-not-allowed");
    let r = reg
        .http
        .post(reg.url("/api/v1/runs"))
        .bearer_auth(&reg.cell)
        .header("content-type", "application/json")
        .body("{\"target_cell\": ")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let r = reg
        .send_untyped(Method::POST, "/api/v1/runs", &reg.cell, "{}")
        .await;
    assert_eq!(r.status(), 415);
    assert_eq!(r.headers()["content-type"], "application/problem+json");
    let (s, b) = reg.get_json("/api/v1/runs/abc", &reg.cell).await;
    assert_problem(s, &b, 400, "invalid-request");
    let (s, b) = reg
        .get_json(&format!("/api/v1/models/{}", "0".repeat(64)), &reg.cell)
        .await;
    assert_problem(s, &b, 404, "not-found");
}
