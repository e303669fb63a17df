//! `docker-compose.yml` cannot run here (no Docker); this checks its structure.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use yaml_serde::Value;

#[test]
fn compose_file_has_registry_with_volume_and_healthcheck() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docker-compose.yml");
    let text = std::fs::read_to_string(path).unwrap();
    let doc: Value = yaml_serde::from_str(&text).unwrap();
    let reg = &doc["services"]["registry"];
    assert!(reg.is_mapping(), "services.registry missing");
    let build = &reg["build"];
    assert_eq!(build["dockerfile"].as_str(), Some("server/Dockerfile"));
    let volumes = reg["volumes"].as_sequence().unwrap();
    let vol = volumes[0].as_str().unwrap();
    let (name, mount) = vol.split_once(':').unwrap();
    assert!(doc["volumes"][name].is_mapping() || doc["volumes"][name].is_null());
    assert!(
        doc["volumes"].as_mapping().unwrap().contains_key(name),
        "named volume {name} not declared"
    );
    let env = reg["environment"].as_mapping().unwrap();
    assert_eq!(env.get("TRANSAM_DATA").and_then(Value::as_str), Some(mount));
    let test = reg["healthcheck"]["test"].as_sequence().unwrap();
    let joined: Vec<&str> = test.iter().filter_map(Value::as_str).collect();
    assert!(joined.join(" ").contains("/health"), "{joined:?}");
    let dockerfile =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/Dockerfile")).unwrap();
    assert!(dockerfile.contains("transam-registry"));
}
