//! Property tests: the reader never panics on arbitrary bytes or on mutations of a valid
//! file (a source or an aggregate), and whatever it accepts is a valid model that writes
//! back to the same model.

// Test helpers panic on failure, which is how a test fails.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod format_common;

use format_common::*;
use proptest::prelude::*;
use transam_models::format::{
    AggregateFile, AnyModelFile, ModelFile, ModelMetadata, inspect, read_aggregate, read_any,
    read_model, write_aggregate, write_model,
};
use transam_models::lineage::sha256_hex;
use transam_models::transam::AggregationMode;
use transam_testkit::ensemble::random_ensemble;
use transam_testkit::raw;

/// The reader's contract on any input: an error, or a model that validates and survives a
/// write/read cycle unchanged.
fn check_any(bytes: &[u8]) -> Result<(), TestCaseError> {
    let listing = inspect(bytes);
    match read_model(bytes) {
        Ok(file) => {
            prop_assert!(listing.is_ok(), "read_model accepted what inspect rejects");
            prop_assert!(file.params.validate().is_ok());
            let again = write_model(&file).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(read_model(&again).ok(), Some(file));
        }
        Err(e) => {
            prop_assert!(!e.code().is_empty());
            prop_assert!(!e.to_string().is_empty());
        }
    }
    // Either kind: an aggregate that is accepted writes back to itself too.
    match read_any(bytes) {
        Ok(AnyModelFile::Aggregate(file)) => {
            prop_assert!(listing.is_ok(), "read_any accepted what inspect rejects");
            prop_assert!(read_model(bytes).is_err());
            let again = write_aggregate(&file).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(read_aggregate(&again).ok(), Some(file));
        }
        Ok(AnyModelFile::Source(file)) => prop_assert_eq!(read_model(bytes).ok(), Some(file)),
        Err(e) => prop_assert!(!e.code().is_empty()),
    }
    Ok(())
}

fn small_aggregate() -> Vec<u8> {
    let aux = random_ensemble(6, 3, 2, &[4], 2);
    let metadata = ModelMetadata::for_aggregate(&aux, sample_env(0.3), "2026-12-24T04:05:06Z", "t");
    let file = AggregateFile {
        metadata,
        mode: AggregationMode::Full,
        parents: vec![sha256_hex(b"a"), sha256_hex(b"b")],
        weights: (0..9).map(|i| i as f32 * 0.1).collect(),
        aux,
    };
    write_aggregate(&file).unwrap()
}

/// `bytes` with its header JSON edited by `edits` (replace, insert or remove a JSON
/// character) and the length prefix recomputed, so the JSON parser and the layout checks,
/// not the length checks, see the damage.
fn edit_header(bytes: &[u8], edits: &[(prop::sample::Index, prop::sample::Index, u8)]) -> Vec<u8> {
    let (header, data) = split(bytes);
    let mut h = header.into_bytes();
    for &(at, ch, op) in edits {
        let c = JSON_CHARS[ch.index(JSON_CHARS.len())];
        match op {
            0 if !h.is_empty() => {
                let i = at.index(h.len());
                h[i] = c;
            }
            1 => {
                let i = at.index(h.len() + 1);
                h.insert(i, c);
            }
            _ if !h.is_empty() => {
                let i = at.index(h.len());
                h.remove(i);
            }
            _ => {}
        }
    }
    raw::join(&h, &data)
}

fn small_valid() -> Vec<u8> {
    let params = random_ensemble(5, 3, 2, &[4, 3], 2);
    let metadata = ModelMetadata::for_params(&params, sample_env(0.0), "2026-12-14T04:05:06Z", "t");
    write_model(&ModelFile { metadata, params }).unwrap()
}

fn split(bytes: &[u8]) -> (String, Vec<u8>) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    (
        String::from_utf8(bytes[8..8 + n].to_vec()).unwrap(),
        bytes[8 + n..].to_vec(),
    )
}

/// 512 cases from a fixed seed, so CI runs are reproducible; set `PROPTEST_RNG_SEED` (or
/// `PROPTEST_CASES`) to explore further.
fn config() -> ProptestConfig {
    let mut config = ProptestConfig::with_cases(512);
    if let Ok(cases) = std::env::var("PROPTEST_CASES") {
        config.cases = cases.parse().unwrap_or(config.cases);
    }
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        config.rng_seed = proptest::test_runner::RngSeed::Fixed(0x7_2A_45_A3);
    }
    config
}

const JSON_CHARS: &[u8] = b"{}[]\":,0123456789.-e \\u";

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        check_any(&bytes)?;
    }

    #[test]
    fn arbitrary_bytes_behind_a_plausible_length(
        body in proptest::collection::vec(any::<u8>(), 0..512),
        cut in 0usize..600,
    ) {
        let n = cut.min(body.len()) as u64;
        let mut bytes = n.to_le_bytes().to_vec();
        bytes.extend_from_slice(&body);
        check_any(&bytes)?;
    }

    #[test]
    fn flipped_bytes(flips in proptest::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 1..8)) {
        // The same flips in a source and in an aggregate.
        for mut bytes in [small_valid(), small_aggregate()] {
            for (i, x) in &flips {
                let i = i.index(bytes.len());
                bytes[i] ^= x;
            }
            check_any(&bytes)?;
        }
    }

    #[test]
    fn truncated(len in any::<prop::sample::Index>()) {
        let bytes = small_valid();
        let len = len.index(bytes.len());
        prop_assert!(read_model(&bytes[..len]).is_err());
        check_any(&bytes[..len])?;
    }

    #[test]
    fn edited_header_json(
        edits in proptest::collection::vec(
            (any::<prop::sample::Index>(), any::<prop::sample::Index>(), 0u8..3), 1..6),
    ) {
        check_any(&edit_header(&small_valid(), &edits))?;
        check_any(&edit_header(&small_aggregate(), &edits))?;
    }

    #[test]
    fn edited_data_section(
        at in any::<prop::sample::Index>(),
        value in prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(0.0f32), Just(-1.0f32), any::<f32>()],
    ) {
        let bytes = small_valid();
        let listing = inspect(&bytes).unwrap();
        let start = listing.data_start() as usize;
        let elems = (bytes.len() - start) / 4;
        let i = start + 4 * at.index(elems);
        let mut edited = bytes.clone();
        edited[i..i + 4].copy_from_slice(&value.to_le_bytes());
        if !value.is_finite() {
            let err = read_model(&edited).unwrap_err();
            prop_assert_eq!(err.code(), "non_finite");
        }
        check_any(&edited)?;
    }

    #[test]
    fn round_trip_over_sizes(
        seed in any::<u64>(),
        d in 1usize..10,
        a in 1usize..5,
        hidden in proptest::collection::vec(1usize..20, 0..4),
        e in 1usize..5,
        phi in -3.2f64..3.2,
    ) {
        let params = random_ensemble(seed, d, a, &hidden, e);
        let metadata = ModelMetadata::for_params(&params, sample_env(phi), "2026-12-14T04:05:06Z", "p");
        let file = ModelFile { metadata, params };
        let bytes = write_model(&file).unwrap();
        prop_assert_eq!(read_model(&bytes).unwrap(), file);
    }
}
