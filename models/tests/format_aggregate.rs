//! The aggregate kind of format version 2 (docs/model-format.md "Aggregates"): round trips,
//! one test per rule of its strict reader (each asserting the variant and that the message
//! names the culprit), and the version rules (version 1 stays sources only, read as before).

// Test helpers panic on failure, which is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod format_common;

use format_common::*;
use transam_models::format::{
    AGGREGATE_FORMAT_VERSION, AggregateFile, AnyModelFile, FORMAT_VERSION, FormatError, ModelKind,
    ModelMetadata, THETA_TENSOR, inspect, is_digest, keys, read_aggregate, read_any, read_model,
    write_aggregate, write_model,
};
use transam_models::lineage::sha256_hex;
use transam_models::transam::AggregationMode;
use transam_testkit::ensemble::random_ensemble;

/// K = 3 parents over an auxiliary ensemble with D = 8, A = 3.
fn sample_aggregate() -> AggregateFile {
    let aux = random_ensemble(31, 8, 3, &[16, 12], 2);
    let mut metadata = ModelMetadata::for_aggregate(
        &aux,
        sample_env(0.3),
        "2026-12-24T04:05:06Z",
        "transam 0.1.0 run seed=0 session=0",
    );
    metadata.extra.insert("cell".into(), "cell-7".into());
    let parents = ["line-a", "line-b", "cell-3"]
        .iter()
        .map(|s| sha256_hex(s.as_bytes()))
        .collect();
    let weights = (0..4 * 8).map(|i| 0.05 * i as f32 - 0.4).collect();
    AggregateFile {
        metadata,
        mode: AggregationMode::Full,
        parents,
        weights,
        aux,
    }
}

fn sample_aggregate_raw() -> RawFile {
    RawFile::decode(&write_aggregate(&sample_aggregate()).unwrap())
}

/// `read_aggregate` and `read_any` refuse `raw` with the same error; returns it.
fn aggregate_error(raw: &RawFile) -> FormatError {
    let bytes = raw.encode();
    inspect(&bytes).expect("header-level checks pass");
    let err = read_aggregate(&bytes).unwrap_err();
    // Compared as text: a NaN in the error is not equal to itself.
    let any = read_any(&bytes).unwrap_err();
    assert_eq!(format!("{any:?}"), format!("{err:?}"), "read_any disagrees");
    err
}

fn set_parents(raw: &mut RawFile, parents: &[String]) {
    raw.metadata.insert(
        keys::PARENTS.into(),
        serde_json::to_string(parents).unwrap(),
    );
}

#[test]
fn aggregate_round_trip_is_exact_and_deterministic() {
    let file = sample_aggregate();
    let bytes = write_aggregate(&file).unwrap();
    assert_eq!(read_aggregate(&bytes).unwrap(), file);
    assert_eq!(
        read_any(&bytes).unwrap(),
        AnyModelFile::Aggregate(file.clone())
    );
    assert_eq!(write_aggregate(&file).unwrap(), bytes, "byte-deterministic");
    let listing = inspect(&bytes).unwrap();
    assert_eq!(listing.metadata[keys::FORMAT_VERSION], "2");
    assert_eq!(listing.metadata[keys::KIND], "aggregate");
    assert_eq!(listing.metadata[keys::AGGREGATION_MODE], "full");
    let parents: Vec<String> = serde_json::from_str(&listing.metadata[keys::PARENTS]).unwrap();
    assert_eq!(parents, file.parents, "row order");
    assert_eq!(listing.tensor(THETA_TENSOR).unwrap().shape, vec![4, 8]);
    // The auxiliary ensemble in the source layout (E·(6H + 2) + 4 tensors) plus θ_agg.
    assert_eq!(listing.tensors.len(), 2 * (6 * 2 + 2) + 4 + 1);
    for mode in [AggregationMode::NoAux, AggregationMode::MeanAgg] {
        let mut f = sample_aggregate();
        f.mode = mode;
        f.weights[3 * 8..].fill(0.0);
        assert_eq!(read_aggregate(&write_aggregate(&f).unwrap()).unwrap(), f);
    }
}

#[test]
fn a_source_of_version_1_reads_and_writes_as_before() {
    let file = sample_file(5);
    assert_eq!(file.metadata.format_version, FORMAT_VERSION);
    assert_eq!(FORMAT_VERSION, 1);
    let bytes = write_model(&file).unwrap();
    let listing = inspect(&bytes).unwrap();
    assert_eq!(listing.metadata[keys::FORMAT_VERSION], "1");
    assert!(
        !listing.metadata.contains_key(keys::KIND),
        "no kind in version 1"
    );
    assert_eq!(read_model(&bytes).unwrap(), file);
    assert_eq!(read_any(&bytes).unwrap(), AnyModelFile::Source(file));
    // Version 1 does not define `transam.kind`, nor an aggregate's keys.
    for key in [keys::KIND, keys::PARENTS, keys::AGGREGATION_MODE] {
        let mut raw = RawFile::decode(&bytes);
        raw.metadata.insert(key.into(), "source".into());
        let err = read_model(&raw.encode()).unwrap_err();
        assert_eq!(
            err,
            FormatError::UnknownMetadataKey {
                key: key.into(),
                version: 1
            }
        );
    }
}

#[test]
fn version_1_sources_are_written_byte_for_byte_as_before_version_2() {
    // sha256 of this file as the writer of revision bbfdf6c (version 1 only) wrote it: a
    // source trained by an old and a new build has one digest, one registry entry.
    assert_eq!(
        sha256_hex(&sample_bytes(21)),
        "c5ec39f7eec9a895df0abd5b40c88e127a416e27b7ddc746ee0b0c83bdbd475a"
    );
}

#[test]
fn a_source_of_version_2_carries_its_kind() {
    let mut file = sample_file(6);
    file.metadata.format_version = AGGREGATE_FORMAT_VERSION;
    let bytes = write_model(&file).unwrap();
    let raw = RawFile::decode(&bytes);
    assert_eq!(raw.metadata[keys::KIND], "source");
    assert_eq!(read_model(&bytes).unwrap(), file);
    assert_eq!(read_any(&bytes).unwrap().kind(), ModelKind::Source);

    let mut no_kind = raw.clone();
    no_kind.metadata.remove(keys::KIND);
    assert_eq!(
        read_model(&no_kind.encode()).unwrap_err(),
        FormatError::MissingMetadataKey { key: keys::KIND }
    );
    let mut bad_kind = raw.clone();
    bad_kind.metadata.insert(keys::KIND.into(), "Source".into());
    let err = read_model(&bad_kind.encode()).unwrap_err();
    assert!(
        matches!(&err, FormatError::InvalidMetadataValue { key, .. } if key == keys::KIND),
        "{err:?}"
    );
    // A source has no parents.
    let mut with_parents = raw;
    with_parents
        .metadata
        .insert(keys::PARENTS.into(), "[]".into());
    assert_eq!(
        read_model(&with_parents.encode()).unwrap_err(),
        FormatError::UnknownMetadataKey {
            key: keys::PARENTS.into(),
            version: 2
        }
    );
}

#[test]
fn each_reader_refuses_the_other_kind() {
    let aggregate = write_aggregate(&sample_aggregate()).unwrap();
    let err = read_model(&aggregate).unwrap_err();
    assert_eq!(
        err,
        FormatError::WrongKind {
            expected: "a source model",
            found: "an aggregate model"
        }
    );
    assert_eq!(err.code(), "wrong_kind");
    let err = read_aggregate(&sample_bytes(1)).unwrap_err();
    assert_eq!(
        err,
        FormatError::WrongKind {
            expected: "an aggregate model",
            found: "a source model"
        }
    );
    assert!(err.to_string().contains("is a source model"), "{err}");
}

#[test]
fn unknown_versions_are_refused_first() {
    for v in ["3", "0", "999"] {
        let mut raw = sample_aggregate_raw();
        raw.metadata.insert(keys::FORMAT_VERSION.into(), v.into());
        raw.metadata.insert("transam.new_in_v3".into(), "x".into());
        let err = aggregate_error(&raw);
        assert_eq!(
            err,
            FormatError::UnsupportedVersion {
                found: v.into(),
                supported: "1 and 2"
            }
        );
        assert!(err.to_string().contains(v), "{err}");
    }
    // An aggregate relabelled as version 1 is a version-1 file: a source, with unknown keys.
    let mut raw = sample_aggregate_raw();
    raw.metadata.insert(keys::FORMAT_VERSION.into(), "1".into());
    let bytes = raw.encode();
    assert_eq!(read_aggregate(&bytes).unwrap_err().code(), "wrong_kind");
    for err in [
        read_model(&bytes).unwrap_err(),
        read_any(&bytes).unwrap_err(),
    ] {
        assert_eq!(
            err,
            FormatError::UnknownMetadataKey {
                key: keys::AGGREGATION_MODE.into(),
                version: 1
            }
        );
    }
}

#[test]
fn theta_with_too_many_or_too_few_rows() {
    for rows in [3u64, 5, 1] {
        let mut raw = sample_aggregate_raw();
        let theta = raw.tensor_mut(THETA_TENSOR);
        theta.shape = vec![rows, 8];
        theta.data = f32_bytes(&vec![0.1; rows as usize * 8]);
        let err = aggregate_error(&raw);
        assert_eq!(
            err,
            FormatError::ThetaRowsMismatch {
                rows,
                parents: 3,
                expected: 4
            }
        );
        assert_eq!(err.code(), "theta_rows_mismatch");
        assert!(err.to_string().contains("K + 1 = 4"), "{err}");
    }
    // One parent fewer in the metadata: the same θ now has a row too many.
    let mut raw = sample_aggregate_raw();
    let parents = sample_aggregate().parents;
    set_parents(&mut raw, &parents[..2]);
    assert_eq!(
        aggregate_error(&raw),
        FormatError::ThetaRowsMismatch {
            rows: 4,
            parents: 2,
            expected: 3
        }
    );
}

#[test]
fn theta_with_the_wrong_column_count_or_rank() {
    let mut raw = sample_aggregate_raw();
    let theta = raw.tensor_mut(THETA_TENSOR);
    theta.shape = vec![4, 7];
    theta.data = f32_bytes(&[0.1; 28]);
    let err = aggregate_error(&raw);
    assert_eq!(
        err,
        FormatError::ThetaColumnsMismatch {
            columns: 7,
            state_dim: 8
        }
    );
    assert_eq!(err.code(), "theta_columns_mismatch");

    for shape in [vec![32], vec![4, 8, 1]] {
        let mut raw = sample_aggregate_raw();
        raw.tensor_mut(THETA_TENSOR).shape = shape.clone();
        let err = aggregate_error(&raw);
        assert!(
            matches!(&err, FormatError::ShapeMismatch { name, actual, expected, .. }
                if name == THETA_TENSOR && *actual == shape && *expected == vec![4, 8]),
            "{err:?}"
        );
    }
}

#[test]
fn a_non_finite_weight_anywhere() {
    for (name, index) in [(THETA_TENSOR, 17), ("member.1.layer.2.bias", 3)] {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut raw = sample_aggregate_raw();
            let t = raw.tensor_mut(name);
            t.data[index * 4..index * 4 + 4].copy_from_slice(&bad.to_le_bytes());
            let err = aggregate_error(&raw);
            assert!(
                matches!(&err, FormatError::NonFinite { name: n, index: i, .. }
                    if n == name && *i == index),
                "{name}: {err:?}"
            );
            assert!(err.to_string().contains(name), "{err}");
        }
    }
    // The writer refuses one too.
    let mut f = sample_aggregate();
    f.weights[5] = f32::NAN;
    assert_eq!(write_aggregate(&f).unwrap_err().code(), "non_finite");
}

#[test]
fn parent_digests_must_be_64_lowercase_hex_characters() {
    let good = sha256_hex(b"x");
    assert!(is_digest(&good));
    let bad = [
        good.to_uppercase(),
        good[..63].to_string(),
        format!("{good}0"),
        format!("{}g", &good[..63]),
        format!("sha256:{}", &good[..57]),
        String::new(),
    ];
    for value in bad {
        assert!(!is_digest(&value), "{value}");
        let mut raw = sample_aggregate_raw();
        let mut parents = sample_aggregate().parents;
        parents[1] = value.clone();
        set_parents(&mut raw, &parents);
        let err = aggregate_error(&raw);
        assert_eq!(
            err,
            FormatError::InvalidParentDigest {
                index: 1,
                value: value.clone()
            }
        );
        assert_eq!(err.code(), "invalid_parent_digest");
        assert!(err.to_string().contains("transam.parents[1]"), "{err}");
    }
    // Not an array of strings at all; no parent at all.
    for value in ["\"abc\"", "[1, 2, 3]", "{}", "[]", ""] {
        let mut raw = sample_aggregate_raw();
        raw.metadata.insert(keys::PARENTS.into(), value.into());
        let err = aggregate_error(&raw);
        assert!(
            matches!(&err, FormatError::InvalidMetadataValue { key, .. } if key == keys::PARENTS),
            "{value}: {err:?}"
        );
    }
}

#[test]
fn duplicate_parents_are_refused() {
    let mut raw = sample_aggregate_raw();
    let mut parents = sample_aggregate().parents;
    parents[2] = parents[0].clone();
    set_parents(&mut raw, &parents);
    let err = aggregate_error(&raw);
    assert_eq!(
        err,
        FormatError::DuplicateParent {
            digest: parents[0].clone(),
            first: 0,
            second: 2
        }
    );
    assert_eq!(err.code(), "duplicate_parent");
    let mut f = sample_aggregate();
    f.parents[1] = f.parents[0].clone();
    assert_eq!(write_aggregate(&f).unwrap_err().code(), "duplicate_parent");
}

#[test]
fn missing_or_extra_tensors() {
    for name in [THETA_TENSOR, "member.0.bn.1.running_var", "target_norm.std"] {
        let mut raw = sample_aggregate_raw();
        raw.remove(name);
        assert_eq!(
            aggregate_error(&raw),
            FormatError::MissingTensor { name: name.into() },
            "{name}"
        );
    }
    for name in [
        "theta_agg.extra",
        "aux.member.0.layer.0.bias",
        "member.2.layer.0.bias",
    ] {
        let mut raw = sample_aggregate_raw();
        let mut extra = raw.tensor_mut("member.0.layer.0.bias").clone();
        extra.name = name.into();
        raw.tensors.push(extra);
        let err = aggregate_error(&raw);
        assert!(
            matches!(&err, FormatError::UnknownTensor { name: n, .. } if n == name),
            "{name}: {err:?}"
        );
    }
}

#[test]
fn metadata_of_an_aggregate() {
    for key in keys::ALL
        .iter()
        .copied()
        .chain([keys::KIND, keys::PARENTS, keys::AGGREGATION_MODE])
    {
        let mut raw = sample_aggregate_raw();
        raw.metadata.remove(key);
        let err = aggregate_error(&raw);
        // Without a kind, a version-2 file is refused for that before anything else.
        assert_eq!(err, FormatError::MissingMetadataKey { key }, "{key}");
    }
    for mode in ["scratch", "Full", ""] {
        let mut raw = sample_aggregate_raw();
        raw.metadata
            .insert(keys::AGGREGATION_MODE.into(), mode.into());
        let err = aggregate_error(&raw);
        assert!(
            matches!(&err, FormatError::InvalidMetadataValue { key, .. } if key == keys::AGGREGATION_MODE),
            "{mode}: {err:?}"
        );
    }
    let mut raw = sample_aggregate_raw();
    raw.metadata
        .insert("transam.grandparents".into(), "[]".into());
    assert_eq!(
        aggregate_error(&raw),
        FormatError::UnknownMetadataKey {
            key: "transam.grandparents".into(),
            version: 2
        }
    );
    // Free keys are kept, as in a source.
    let file = read_aggregate(&sample_aggregate_raw().encode()).unwrap();
    assert_eq!(file.metadata.extra["cell"], "cell-7");
}

#[test]
fn a_no_aux_aggregate_has_a_zero_auxiliary_row() {
    let mut f = sample_aggregate();
    f.mode = AggregationMode::NoAux;
    assert_eq!(
        write_aggregate(&f).unwrap_err(),
        FormatError::AuxRowNotZero {
            row: 3,
            dim: 0,
            value: f.weights[24]
        }
    );
    f.weights[3 * 8..].fill(0.0);
    let mut raw = RawFile::decode(&write_aggregate(&f).unwrap());
    let theta = raw.tensor_mut(THETA_TENSOR);
    theta.data[(24 + 5) * 4..(24 + 6) * 4].copy_from_slice(&0.25f32.to_le_bytes());
    let err = aggregate_error(&raw);
    assert_eq!(
        err,
        FormatError::AuxRowNotZero {
            row: 3,
            dim: 5,
            value: 0.25
        }
    );
    assert_eq!(err.code(), "aux_row_not_zero");
}

#[test]
fn the_writer_refuses_what_the_reader_would() {
    let mut f = sample_aggregate();
    f.weights.pop();
    assert_eq!(write_aggregate(&f).unwrap_err().code(), "metadata_mismatch");

    let mut f = sample_aggregate();
    f.mode = AggregationMode::Scratch;
    let err = write_aggregate(&f).unwrap_err();
    assert!(
        matches!(&err, FormatError::InvalidMetadataValue { key, .. } if key == keys::AGGREGATION_MODE),
        "{err:?}"
    );

    let mut f = sample_aggregate();
    f.parents.clear();
    f.weights.truncate(8);
    assert_eq!(
        write_aggregate(&f).unwrap_err().code(),
        "invalid_metadata_value"
    );

    let mut f = sample_aggregate();
    f.parents[0] = "ABC".into();
    assert_eq!(
        write_aggregate(&f).unwrap_err().code(),
        "invalid_parent_digest"
    );

    let mut f = sample_aggregate();
    f.metadata.format_version = 1;
    assert_eq!(
        write_aggregate(&f).unwrap_err().code(),
        "invalid_metadata_value"
    );

    let mut f = sample_aggregate();
    f.metadata.ensemble_size = 3;
    assert_eq!(write_aggregate(&f).unwrap_err().code(), "metadata_mismatch");

    let mut f = sample_aggregate();
    f.aux.target_norm.std[0] = 0.0;
    assert_eq!(write_aggregate(&f).unwrap_err().code(), "invalid_params");
}
