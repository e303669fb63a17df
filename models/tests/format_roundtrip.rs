//! Write → read round trips, determinism, agreement with the `safetensors` crate's writer,
//! and the writer's own refusals.

mod format_common;

use std::collections::HashMap;

use format_common::*;
use safetensors::tensor::{Dtype, TensorView};
use transam_models::format::{
    FormatError, HEADER_CAP, ModelFile, ModelMetadata, inspect, keys, layout_len, read_model,
    read_model_file, write_model, write_model_file,
};
use transam_testkit::ensemble::random_ensemble;

#[test]
fn round_trip_preserves_params_and_metadata() {
    for (seed, hidden, e) in [
        (1u64, vec![16, 12], 3),
        (2, vec![200, 200], 5),
        (3, vec![], 1),
    ] {
        let params = random_ensemble(seed, 8, 3, &hidden, e);
        let mut metadata = ModelMetadata::for_params(
            &params,
            sample_env(0.6),
            "2026-12-14T04:05:06.123+01:00",
            format!("transam 0.1.0 source train seed={seed}"),
        );
        metadata.extra.insert("cell".into(), "line-7".into());
        metadata.env.phi = 0.1 + 0.2; // not exactly representable in short decimal
        let file = ModelFile { metadata, params };
        let bytes = write_model(&file).unwrap();
        let back = read_model(&bytes).unwrap();
        assert_eq!(back, file, "seed {seed}");
        assert_eq!(back.metadata.env.phi.to_bits(), (0.1f64 + 0.2).to_bits());
    }
}

#[test]
fn writing_is_deterministic() {
    // safetensors::serialize keeps metadata in a HashMap whose order changes per instance;
    // our writer must give identical bytes (the registry's version id is their sha256).
    let file = sample_file(7);
    let first = write_model(&file).unwrap();
    for _ in 0..8 {
        assert_eq!(write_model(&file).unwrap(), first);
    }
}

#[test]
fn agrees_with_the_safetensors_crate_writer() {
    let file = sample_file(11);
    let ours = write_model(&file).unwrap();
    let ours_parsed = safetensors::SafeTensors::deserialize(&ours).unwrap();

    // The same tensors and metadata through safetensors::serialize.
    let listing = inspect(&ours).unwrap();
    let views: Vec<(String, TensorView)> = ours_parsed
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            (
                n,
                TensorView::new(Dtype::F32, v.shape().to_vec(), v.data()).unwrap(),
            )
        })
        .collect();
    let meta: HashMap<String, String> = listing.metadata.clone().into_iter().collect();
    let theirs = safetensors::serialize(views, Some(meta)).unwrap();

    assert_eq!(theirs.len(), ours.len());
    // Same data section byte for byte (same tensor order and offsets).
    let start = listing.data_start() as usize;
    assert_eq!(theirs[start..], ours[start..]);
    let theirs_listing = inspect(&theirs).unwrap();
    assert_eq!(theirs_listing, listing);
    assert_eq!(read_model(&theirs).unwrap(), file);
}

#[test]
fn inspect_lists_every_tensor_in_data_order() {
    let file = sample_file(5);
    let bytes = write_model(&file).unwrap();
    let listing = inspect(&bytes).unwrap();
    assert_eq!(listing.tensors.len(), layout_len(&file.metadata).unwrap());
    assert_eq!(listing.tensors.len(), 3 * (2 * 3 + 4 * 2) + 4);
    let mut cursor = 0;
    for t in &listing.tensors {
        assert_eq!(t.dtype, "F32");
        assert_eq!(t.begin, cursor);
        assert_eq!(t.end - t.begin, 4 * t.elements());
        cursor = t.end;
    }
    assert_eq!(cursor, listing.data_len);
    assert_eq!(
        8 + listing.header_len + listing.data_len,
        bytes.len() as u64
    );
    assert_eq!(listing.header_len % 8, 0, "header padded to 8 bytes");
    let w = listing.tensor("member.2.layer.0.weight").unwrap();
    assert_eq!(w.shape, vec![16, 11]);
    assert_eq!(
        listing.tensor("member.1.bn.1.running_var").unwrap().shape,
        vec![12]
    );
    assert_eq!(
        listing.tensor("member.0.layer.2.weight").unwrap().shape,
        vec![8, 12]
    );
    assert_eq!(listing.tensor("input_norm.std").unwrap().shape, vec![11]);
    assert_eq!(listing.tensor("target_norm.mean").unwrap().shape, vec![8]);
    assert_eq!(listing.metadata[keys::HIDDEN], "[16,12]");
    assert_eq!(listing.metadata[keys::FORMAT_VERSION], "1");
    assert_eq!(listing.metadata["description"], "test source φ=−0.3");
}

#[test]
fn file_round_trip_replaces_atomically() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("source.safetensors");
    let a = sample_file(1);
    let b = sample_file(2);
    write_model_file(&path, &a).unwrap();
    assert_eq!(read_model_file(&path).unwrap(), a);
    write_model_file(&path, &b).unwrap();
    assert_eq!(read_model_file(&path).unwrap(), b);
    // Only the target remains: no temporary files left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("source.safetensors")]);

    let err = read_model_file(dir.path().join("absent.safetensors")).unwrap_err();
    assert_eq!(err.code(), "io");
    assert!(err.to_string().contains("absent.safetensors"), "{err}");
    let err = write_model_file(dir.path().join("no/such/dir/x.safetensors"), &a).unwrap_err();
    assert_eq!(err.code(), "io");
}

#[test]
fn writer_refuses_metadata_that_disagrees_with_params() {
    let base = sample_file(3);
    type Edit = Box<dyn Fn(&mut ModelFile)>;
    let cases: Vec<(&str, Edit)> = vec![
        ("state_dim", Box::new(|f| f.metadata.state_dim = 7)),
        ("action_dim", Box::new(|f| f.metadata.action_dim = 2)),
        ("ensemble_size", Box::new(|f| f.metadata.ensemble_size = 4)),
        ("hidden", Box::new(|f| f.metadata.hidden = vec![16, 13])),
        (
            "bn_eps",
            Box::new(|f| f.params.members[1].norms[0].eps = 1e-3),
        ),
    ];
    for (field, edit) in cases {
        let mut f = base.clone();
        edit(&mut f);
        match write_model(&f) {
            Err(FormatError::MetadataMismatch { field: got, .. }) => assert_eq!(got, field),
            other => panic!("{field}: expected a mismatch, got {other:?}"),
        }
    }
}

#[test]
fn writer_refuses_what_the_reader_would_reject() {
    let mut f = sample_file(4);
    f.params.input_norm.std[2] = 0.0;
    assert_eq!(write_model(&f).unwrap_err().code(), "invalid_params");

    let mut f = sample_file(4);
    f.params.members[0].layers[1].bias[0] = f32::NAN;
    assert_eq!(write_model(&f).unwrap_err().code(), "invalid_params");

    let mut f = sample_file(4);
    f.metadata.created_at = "14/12/2026".into();
    let err = write_model(&f).unwrap_err();
    assert!(
        matches!(&err, FormatError::InvalidMetadataValue { key, .. } if key == keys::CREATED_AT),
        "{err:?}"
    );

    let mut f = sample_file(4);
    f.metadata.env.phi = f64::INFINITY;
    let err = write_model(&f).unwrap_err();
    assert!(
        matches!(&err, FormatError::InvalidMetadataValue { key, .. } if key == keys::ENV),
        "{err:?}"
    );

    let mut f = sample_file(4);
    f.metadata.extra.insert("transam.note".into(), "x".into());
    let err = write_model(&f).unwrap_err();
    assert!(
        matches!(&err, FormatError::InvalidMetadataValue { key, .. } if key == "transam.note"),
        "{err:?}"
    );

    let mut f = sample_file(4);
    f.metadata.extra.insert("a\0b".into(), "x".into());
    assert_eq!(write_model(&f).unwrap_err().code(), "invalid_name");

    let mut f = sample_file(4);
    f.metadata.format_version = 3;
    assert_eq!(write_model(&f).unwrap_err().code(), "unsupported_version");

    // A header above the cap (a huge free metadata entry) is refused, not written.
    let mut f = sample_file(4);
    f.metadata
        .extra
        .insert("description".into(), "x".repeat(HEADER_CAP as usize));
    assert_eq!(write_model(&f).unwrap_err().code(), "header_too_large");
}

#[test]
fn metadata_map_round_trip() {
    let f = sample_file(9);
    let map = f.metadata.to_map().unwrap();
    assert_eq!(map[keys::BN_EPS], "0.00001");
    assert_eq!(map[keys::CREATED_AT], "2026-12-14T04:05:06Z");
    let env: serde_json::Value = serde_json::from_str(&map[keys::ENV]).unwrap();
    assert_eq!(env["driver"], "sim");
    assert_eq!(env["phi"], -0.3);
    assert_eq!(env["params"]["seed"], 3);
    assert_eq!(ModelMetadata::from_map(&map).unwrap(), f.metadata);
}

#[test]
fn timestamps_are_rfc3339() {
    let t = std::time::UNIX_EPOCH + std::time::Duration::from_secs(1_800_000_000);
    assert_eq!(
        transam_models::format::timestamp_rfc3339(t).unwrap(),
        "2027-01-15T08:00:00Z"
    );
}
