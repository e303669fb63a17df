//! One test per rule of the strict reader (docs/reference.md "Model files",
//! docs/model-format.md "Validation rules"), each asserting the specific error variant and
//! that its message names the culprit.

// Test helpers panic on failure, which is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod format_common;

use format_common::*;
use transam_models::format::{FormatError, HEADER_CAP, ModelMetadata, inspect, keys, read_model};
use transam_testkit::raw;

/// Both entry points reject `bytes` with the same error; returns it.
fn header_error(bytes: &[u8]) -> FormatError {
    let a = inspect(bytes).unwrap_err();
    let b = read_model(bytes).unwrap_err();
    assert_eq!(a, b, "inspect and read_model disagree");
    a
}

/// The error of a file whose header is the JSON object of `entries`, followed by `data`.
fn entries_error(entries: &[String], data: &[u8]) -> FormatError {
    let header = format!("{{{}}}", entries.join(","));
    header_error(&raw::join(header.as_bytes(), data))
}

fn tensor(name: &str, offsets: (u64, u64), shape: &str) -> String {
    format!(
        "\"{name}\":{{\"dtype\":\"F32\",\"shape\":{shape},\"data_offsets\":[{},{}]}}",
        offsets.0, offsets.1
    )
}

#[test]
fn file_shorter_than_eight_bytes() {
    for len in 0..8 {
        let err = header_error(&vec![0u8; len]);
        assert_eq!(err, FormatError::FileTooShort { len });
        assert_eq!(err.code(), "file_too_short");
    }
}

#[test]
fn header_length_above_the_cap() {
    for n in [HEADER_CAP + 1, u64::MAX / 2, u64::MAX] {
        let mut bytes = n.to_le_bytes().to_vec();
        bytes.extend_from_slice(b"{}");
        assert_eq!(
            header_error(&bytes),
            FormatError::HeaderTooLarge {
                header_len: n,
                cap: HEADER_CAP
            }
        );
    }
}

#[test]
fn header_length_beyond_the_file() {
    let mut bytes = 100u64.to_le_bytes().to_vec();
    bytes.extend_from_slice(b"{}  ");
    let err = header_error(&bytes);
    assert_eq!(
        err,
        FormatError::HeaderBeyondFile {
            header_len: 100,
            available: 4
        }
    );
    assert_eq!(err.code(), "header_beyond_file");
}

#[test]
fn header_not_utf8() {
    let err = header_error(&raw::join(b"{\"a\xff\":1}", b""));
    assert_eq!(err, FormatError::InvalidUtf8 { offset: 3 });
}

#[test]
fn header_not_an_object() {
    for header in [&b"[1,2]"[..], b"\"x\"", b"  {}", b"null"] {
        let err = header_error(&raw::join(header, b""));
        assert_eq!(err.code(), "header_not_object", "{header:?}: {err}");
    }
}

#[test]
fn header_not_json() {
    for header in [
        &b"{"[..],
        b"{\"a\":",
        b"{}}",
        b"{} x",
        b"{\"a\" 1}",
        b"{'a':1}",
        b"",
    ] {
        let err = header_error(&raw::join(header, b""));
        assert!(
            matches!(
                err,
                FormatError::InvalidJson { .. } | FormatError::HeaderNotObject { .. }
            ),
            "{header:?}: {err:?}"
        );
        if !header.is_empty() {
            assert_eq!(err.code(), "invalid_json", "{header:?}");
        }
    }
    // Space padding after the object is allowed (the reference writer pads to 8 bytes).
    let listing = inspect(&raw::join(b"{}      ", b"")).unwrap();
    assert!(listing.tensors.is_empty());
}

#[test]
fn duplicate_tensor_names() {
    let header = format!(
        "{{{},{}}}",
        tensor("w", (0, 4), "[1]"),
        tensor("w", (4, 8), "[1]")
    );
    // A plain JSON map silently keeps the last entry...
    let plain: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&header).unwrap();
    assert_eq!(plain.len(), 1);
    // ...the strict reader does not.
    let err = header_error(&raw::join(header.as_bytes(), &[0; 8]));
    assert_eq!(err, FormatError::DuplicateTensor { name: "w".into() });
    assert!(err.to_string().contains("`w`"));

    // Equal after unescaping is equal.
    let err = entries_error(
        &[tensor("w", (0, 4), "[1]"), tensor("\\u0077", (4, 8), "[1]")],
        &[0; 8],
    );
    assert_eq!(err.code(), "duplicate_tensor");

    // Two `__metadata__` entries.
    let header = r#"{"__metadata__":{"a":"1"},"__metadata__":{"a":"2"}}"#;
    let err = header_error(&raw::join(header.as_bytes(), b""));
    assert_eq!(
        err,
        FormatError::DuplicateTensor {
            name: "__metadata__".into()
        }
    );
}

#[test]
fn duplicate_metadata_keys() {
    let header = r#"{"__metadata__":{"transam.state_dim":"8","transam.state_dim":"9"}}"#;
    let err = header_error(&raw::join(header.as_bytes(), b""));
    assert_eq!(
        err,
        FormatError::DuplicateMetadataKey {
            key: keys::STATE_DIM.into()
        }
    );
}

#[test]
fn empty_or_nul_names() {
    for (name, json) in [("", "\"\""), ("a\0b", "\"a\\u0000b\"")] {
        let header =
            format!("{{{json}:{{\"dtype\":\"F32\",\"shape\":[1],\"data_offsets\":[0,4]}}}}");
        let err = header_error(&raw::join(header.as_bytes(), &[0; 4]));
        assert!(
            matches!(&err, FormatError::InvalidName { name: n, .. } if n == name),
            "{err:?}"
        );
    }
    let header = r#"{"__metadata__":{"":"x"}}"#;
    assert_eq!(
        header_error(&raw::join(header.as_bytes(), b"")).code(),
        "invalid_name"
    );
}

#[test]
fn malformed_tensor_entries() {
    for entry in [
        r#"{"dtype":"F32","shape":[1]}"#,
        r#"{"dtype":"F32","shape":[1],"data_offsets":[0,4],"extra":1}"#,
        r#"{"dtype":"F32","shape":[-1],"data_offsets":[0,4]}"#,
        r#"{"dtype":"F32","shape":[1.5],"data_offsets":[0,4]}"#,
        r#"{"dtype":"F32","shape":[1],"data_offsets":[0,4,8]}"#,
        r#"{"dtype":"F32","shape":[1],"data_offsets":[0]}"#,
        r#"{"dtype":"F32","shape":[1],"data_offsets":[0,18446744073709551616]}"#,
        r#"{"dtype":"F32","dtype":"F32","shape":[1],"data_offsets":[0,4]}"#,
        r#"{"dtype":32,"shape":[1],"data_offsets":[0,4]}"#,
        r#"[1,2,3]"#,
        r#""tensor""#,
    ] {
        let header = format!("{{\"t\":{entry}}}");
        let err = header_error(&raw::join(header.as_bytes(), &[0; 4]));
        assert!(
            matches!(&err, FormatError::InvalidTensorEntry { name, .. } if name == "t"),
            "{entry}: {err:?}"
        );
        assert!(err.to_string().contains("`t`"), "{err}");
    }
}

#[test]
fn dtype_other_than_f32() {
    for dtype in ["F64", "F16", "BF16", "I32", "U8", "BOOL", "f32", "XYZ"] {
        let header =
            format!("{{\"w\":{{\"dtype\":\"{dtype}\",\"shape\":[2],\"data_offsets\":[0,8]}}}}");
        let err = header_error(&raw::join(header.as_bytes(), &[0; 8]));
        assert_eq!(
            err,
            FormatError::DtypeNotAllowed {
                name: "w".into(),
                dtype: dtype.into()
            }
        );
    }
}

#[test]
fn shape_byte_size_overflow() {
    let err = entries_error(&[tensor("big", (0, 4), "[4294967296,4294967296]")], &[0; 4]);
    assert_eq!(err.code(), "shape_overflow");
    assert!(err.to_string().contains("`big`"));
    // 2^62 elements × 4 bytes overflows too, though the element count alone does not.
    assert_eq!(
        entries_error(&[tensor("big", (0, 4), "[4611686018427387904]")], &[0; 4]).code(),
        "shape_overflow"
    );
}

#[test]
fn inverted_span() {
    let err = entries_error(&[tensor("w", (8, 4), "[1]")], &[0; 8]);
    assert_eq!(
        err,
        FormatError::InvertedSpan {
            name: "w".into(),
            begin: 8,
            end: 4
        }
    );
}

#[test]
fn span_disagrees_with_shape() {
    let err = entries_error(&[tensor("w", (0, 12), "[2]")], &[0; 12]);
    assert_eq!(
        err,
        FormatError::SpanSizeMismatch {
            name: "w".into(),
            shape: vec![2],
            expected: 8,
            actual: 12
        }
    );
    // A scalar is one element.
    assert_eq!(
        entries_error(&[tensor("s", (0, 0), "[]")], b"").code(),
        "span_size_mismatch"
    );
}

#[test]
fn spans_with_holes() {
    // Not starting at 0.
    let err = entries_error(&[tensor("w", (4, 8), "[1]")], &[0; 8]);
    assert_eq!(
        err,
        FormatError::SpanGap {
            name: "w".into(),
            begin: 0,
            end: 4
        }
    );
    // A hole between two tensors.
    let err = entries_error(
        &[tensor("b", (12, 16), "[1]"), tensor("a", (0, 4), "[1]")],
        &[0; 16],
    );
    assert_eq!(
        err,
        FormatError::SpanGap {
            name: "b".into(),
            begin: 4,
            end: 12
        }
    );
}

#[test]
fn overlapping_spans() {
    let err = entries_error(
        &[tensor("a", (0, 8), "[2]"), tensor("b", (4, 12), "[2]")],
        &[0; 12],
    );
    assert_eq!(
        err,
        FormatError::SpanOverlap {
            first: "a".into(),
            second: "b".into()
        }
    );
    // Two tensors sharing the same bytes.
    assert_eq!(
        entries_error(
            &[tensor("a", (0, 4), "[1]"), tensor("b", (0, 4), "[1]")],
            &[0; 4]
        )
        .code(),
        "span_overlap"
    );
}

#[test]
fn data_not_ending_at_end_of_file() {
    // Trailing bytes.
    let err = entries_error(&[tensor("w", (0, 8), "[2]")], &[0; 9]);
    assert_eq!(
        err,
        FormatError::DataLengthMismatch {
            data_end: 8,
            available: 9
        }
    );
    // Truncated data.
    let err = entries_error(&[tensor("w", (0, 8), "[2]")], &[0; 7]);
    assert_eq!(
        err,
        FormatError::DataLengthMismatch {
            data_end: 8,
            available: 7
        }
    );
    // A truncated real file.
    let bytes = sample_bytes(1);
    assert_eq!(
        header_error(&bytes[..bytes.len() - 1]).code(),
        "data_length_mismatch"
    );
}

#[test]
fn metadata_not_a_string_map() {
    for meta in [
        r#"[1]"#,
        r#""text""#,
        r#"{"a":1}"#,
        r#"{"a":null}"#,
        r#"{"a":{"b":"c"}}"#,
        r#"{"a":["x"]}"#,
    ] {
        let header = format!("{{\"__metadata__\":{meta}}}");
        let err = header_error(&raw::join(header.as_bytes(), b""));
        assert_eq!(err.code(), "metadata_not_string_map", "{meta}: {err}");
    }
    let header = r#"{"__metadata__":{"ok":"1","bad":2}}"#;
    let err = header_error(&raw::join(header.as_bytes(), b""));
    assert!(err.to_string().contains("`bad`"), "{err}");
}

// ---- Model-level rules (read_model only; the header itself is well-formed) ----

fn model_error(raw: &RawFile) -> FormatError {
    let bytes = raw.encode();
    inspect(&bytes).expect("header-level checks pass");
    read_model(&bytes).unwrap_err()
}

fn valid_raw() -> RawFile {
    RawFile::decode(&sample_bytes(21))
}

#[test]
fn unsupported_format_version() {
    for v in ["3", "0", "999"] {
        let mut raw = valid_raw();
        raw.metadata.insert(keys::FORMAT_VERSION.into(), v.into());
        // A newer version may add keys; the version error must still come first.
        raw.metadata.insert("transam.new_in_v3".into(), "x".into());
        assert_eq!(
            model_error(&raw),
            FormatError::UnsupportedVersion {
                found: v.into(),
                supported: "1 and 2"
            }
        );
    }
    let mut raw = valid_raw();
    raw.metadata
        .insert(keys::FORMAT_VERSION.into(), "v1".into());
    assert_eq!(model_error(&raw).code(), "invalid_metadata_value");
}

#[test]
fn missing_metadata_keys() {
    for key in keys::ALL {
        let mut raw = valid_raw();
        raw.metadata.remove(key);
        assert_eq!(
            model_error(&raw),
            FormatError::MissingMetadataKey { key },
            "{key}"
        );
    }
    // No `__metadata__` at all.
    let mut raw = valid_raw();
    raw.metadata.clear();
    assert_eq!(
        model_error(&raw),
        FormatError::MissingMetadataKey {
            key: keys::FORMAT_VERSION
        }
    );
}

#[test]
fn unknown_keys_in_our_namespace() {
    let mut raw = valid_raw();
    raw.metadata.insert("transam.colour".into(), "red".into());
    assert_eq!(
        model_error(&raw),
        FormatError::UnknownMetadataKey {
            key: "transam.colour".into(),
            version: 1
        }
    );
    // Keys outside it are free entries.
    let mut raw = valid_raw();
    raw.metadata.insert("format".into(), "pt".into());
    let file = read_model(&raw.encode()).unwrap();
    assert_eq!(file.metadata.extra["format"], "pt");
}

#[test]
fn invalid_metadata_values() {
    let cases = [
        (keys::STATE_DIM, "0"),
        (keys::STATE_DIM, "-8"),
        (keys::STATE_DIM, "+8"),
        (keys::STATE_DIM, " 8"),
        (keys::STATE_DIM, "8.0"),
        (keys::STATE_DIM, "99999999999999999999999"),
        (keys::ACTION_DIM, "three"),
        (keys::ACTION_DIM, "18446744073709551615"),
        (keys::ENSEMBLE_SIZE, "0"),
        (keys::HIDDEN, "16,12"),
        (keys::HIDDEN, "[16,0]"),
        (keys::HIDDEN, "[16,-1]"),
        (keys::HIDDEN, "{}"),
        (keys::BN_EPS, "0"),
        (keys::BN_EPS, "-1e-5"),
        (keys::BN_EPS, "NaN"),
        (keys::BN_EPS, "inf"),
        (keys::BN_EPS, "small"),
        (keys::ENV, "sim"),
        (keys::ENV, r#"{"driver":"sim"}"#),
        (keys::ENV, r#"{"driver":"","phi":0.3}"#),
        (keys::ENV, r#"{"driver":"sim","phi":"0.3"}"#),
        (keys::ENV, r#"{"driver":"sim","phi":0.3,"colour":1}"#),
        (keys::ENV, r#"{"driver":"sim","phi":1e999}"#),
        (keys::CREATED_AT, "yesterday"),
        (keys::CREATED_AT, "2026-12-14"),
        (keys::CREATED_AT, "2026-13-14T04:05:06Z"),
        (keys::CREATED_AT, "2026-12-14T04:05:06"),
    ];
    for (key, value) in cases {
        let mut raw = valid_raw();
        raw.metadata.insert(key.into(), value.into());
        let err = model_error(&raw);
        assert!(
            matches!(&err, FormatError::InvalidMetadataValue { key: k, value: v, .. } if k == key && v == value),
            "{key}={value}: {err:?}"
        );
        assert!(err.to_string().contains(key), "{err}");
    }
    // The writer checks the same rules: a default-constructed env name is refused.
    let mut file = sample_file(2);
    file.metadata.env.driver.clear();
    assert_eq!(
        transam_models::format::write_model(&file)
            .unwrap_err()
            .code(),
        "invalid_metadata_value"
    );
    // Optional `params` in the env object.
    let mut raw = valid_raw();
    raw.metadata
        .insert(keys::ENV.into(), r#"{"driver":"ur5","phi":0}"#.into());
    let file = read_model(&raw.encode()).unwrap();
    assert_eq!(file.metadata.env.driver, "ur5");
    assert!(file.metadata.env.params.is_empty());
}

#[test]
fn missing_tensors() {
    for name in [
        "member.0.layer.0.weight",
        "member.2.layer.2.bias",
        "member.1.bn.1.running_var",
        "input_norm.mean",
        "target_norm.std",
    ] {
        let mut raw = valid_raw();
        raw.remove(name);
        assert_eq!(
            model_error(&raw),
            FormatError::MissingTensor { name: name.into() }
        );
    }
    // Metadata claiming a huge ensemble: reported quickly as a missing member, not an
    // attempt to allocate a billion members.
    let mut raw = valid_raw();
    raw.metadata
        .insert(keys::ENSEMBLE_SIZE.into(), "1000000000".into());
    assert_eq!(
        model_error(&raw),
        FormatError::MissingTensor {
            name: "member.3.layer.0.weight".into()
        }
    );
}

#[test]
fn unknown_tensors() {
    let extra = |name: &str, shape: Vec<u64>| {
        let mut raw = valid_raw();
        let n: u64 = shape.iter().product();
        raw.tensors.push(RawTensor {
            name: name.into(),
            dtype: "F32".into(),
            shape,
            data: f32_bytes(&vec![0.5; n as usize]),
        });
        model_error(&raw)
    };
    for name in [
        "extra",
        "member.0.layer.0.weights",
        "member.01.layer.0.weight",
        "member.+1.layer.0.weight",
        "member.0.layer.0",
        "member.0.bn.0.var",
        "input_norm.mean.x",
        "member..layer.0.weight",
    ] {
        let err = extra(name, vec![1]);
        assert!(
            matches!(&err, FormatError::UnknownTensor { name: n, .. } if n == name),
            "{name}: {err:?}"
        );
    }
    // Well-formed names beyond the metadata's sizes.
    let err = extra("member.3.layer.0.weight", vec![16, 11]);
    assert!(
        err.to_string().contains("transam.ensemble_size is 3"),
        "{err}"
    );
    let err = extra("member.0.layer.3.bias", vec![8]);
    assert_eq!(err.code(), "unknown_tensor");
    let err = extra("member.0.bn.2.gamma", vec![8]);
    assert_eq!(err.code(), "unknown_tensor");
}

#[test]
fn shapes_disagreeing_with_metadata() {
    // Transposed weight.
    let mut raw = valid_raw();
    raw.tensor_mut("member.1.layer.0.weight").shape = vec![11, 16];
    let err = model_error(&raw);
    assert_eq!(
        err,
        FormatError::ShapeMismatch {
            name: "member.1.layer.0.weight".into(),
            actual: vec![11, 16],
            expected: vec![16, 11],
            from: "transam.state_dim, transam.action_dim, transam.hidden".into()
        }
    );
    // Hidden sizes in the metadata that the tensors do not have.
    let mut raw = valid_raw();
    raw.metadata.insert(keys::HIDDEN.into(), "[16,13]".into());
    assert_eq!(model_error(&raw).code(), "shape_mismatch");
    // State dim in the metadata that the tensors do not have.
    let mut raw = valid_raw();
    raw.metadata.insert(keys::STATE_DIM.into(), "7".into());
    assert_eq!(model_error(&raw).code(), "shape_mismatch");
    // Ensemble size smaller than the members present.
    let mut raw = valid_raw();
    raw.metadata.insert(keys::ENSEMBLE_SIZE.into(), "2".into());
    assert_eq!(model_error(&raw).code(), "unknown_tensor");
    // A flattened weight.
    let mut raw = valid_raw();
    raw.tensor_mut("member.0.layer.2.weight").shape = vec![96];
    assert_eq!(model_error(&raw).code(), "shape_mismatch");
}

#[test]
fn non_finite_values_name_the_tensor() {
    for (name, index, value) in [
        ("member.2.layer.1.weight", 17usize, f32::NAN),
        ("input_norm.std", 0, f32::INFINITY),
        ("member.0.bn.0.running_mean", 15, f32::NEG_INFINITY),
    ] {
        let mut raw = valid_raw();
        let t = raw.tensor_mut(name);
        t.data[4 * index..4 * index + 4].copy_from_slice(&value.to_le_bytes());
        let err = model_error(&raw);
        match &err {
            FormatError::NonFinite {
                name: n,
                index: i,
                value: v,
            } => {
                assert_eq!((n.as_str(), *i), (name, index));
                assert_eq!(v.to_bits(), value.to_bits());
            }
            other => panic!("{name}: {other:?}"),
        }
        assert!(err.to_string().contains(name), "{err}");
    }
}

#[test]
fn values_outside_their_domain() {
    let mut raw = valid_raw();
    raw.tensor_mut("target_norm.std").data[..4].copy_from_slice(&0f32.to_le_bytes());
    let err = model_error(&raw);
    assert_eq!(err.code(), "invalid_params");
    assert!(err.to_string().contains("target_norm std[0]"), "{err}");

    let mut raw = valid_raw();
    raw.tensor_mut("member.1.bn.0.running_var").data[8..12].copy_from_slice(&(-1f32).to_le_bytes());
    assert_eq!(model_error(&raw).code(), "invalid_params");
}

#[test]
fn the_valid_base_file_reads() {
    // Guards the tests above: every rejection is caused by its edit alone.
    let raw = valid_raw();
    let file = read_model(&raw.encode()).unwrap();
    assert_eq!(file, read_model(&sample_bytes(21)).unwrap());
    assert_eq!(
        file.metadata,
        ModelMetadata::from_map(&raw.metadata).unwrap()
    );
}

#[test]
fn deeply_nested_json_is_an_error_not_a_stack_overflow() {
    for header in [
        format!("{{\"t\":{}", "[".repeat(100_000)),
        format!("{{\"__metadata__\":{}", "{\"a\":".repeat(100_000)),
        format!(
            "{{\"t\":{{\"dtype\":\"F32\",\"shape\":{}}}}}",
            "[".repeat(50_000)
        ),
    ] {
        let err = header_error(&raw::join(header.as_bytes(), b""));
        assert!(
            matches!(
                err.code(),
                "invalid_json" | "invalid_tensor_entry" | "metadata_not_string_map"
            ),
            "{err:?}"
        );
    }
}

#[test]
fn metadata_claiming_huge_sizes_is_rejected_from_the_tensors() {
    // A hostile header may list a million hidden widths; the reader must judge it by the
    // tensors present, never allocate or loop by the claimed sizes per tensor.
    let mut raw = valid_raw();
    let hidden = serde_json::to_string(&vec![16usize; 1_000_000]).unwrap();
    raw.metadata.insert(keys::HIDDEN.into(), hidden);
    let err = model_error(&raw);
    assert!(
        matches!(&err, FormatError::ShapeMismatch { name, .. } if name == "member.0.bn.1.beta"),
        "{err:?}"
    );
}
