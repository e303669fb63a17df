//! `docker-compose.yml` cannot run here (no Docker); this checks its structure.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use yaml_serde::Value;

#[test]
fn compose_file_has_registry_with_volume_and_healthcheck() {
    let doc = compose();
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

fn compose() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docker-compose.yml");
    let mut doc: Value = yaml_serde::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    // `<<: *scale-env` merge keys, as docker-compose resolves them.
    doc.apply_merge().unwrap();
    doc
}

fn env_of<'a>(service: &'a Value, key: &str) -> &'a str {
    service["environment"][key]
        .as_str()
        .unwrap_or_else(|| panic!("environment.{key} missing"))
}

/// The `scale` profile: PostgreSQL, MinIO, two replicas on the same database URL and
/// bucket, and nginx in front whose upstreams are exactly those replicas.
#[test]
fn scale_profile_runs_two_replicas_on_shared_stores_behind_nginx() {
    let doc = compose();
    let services = doc["services"].as_mapping().unwrap();
    let in_scale = |name: &str| {
        let profiles = doc["services"][name]["profiles"].as_sequence();
        profiles.is_some_and(|p| p.iter().any(|v| v.as_str() == Some("scale")))
    };
    for name in [
        "postgres",
        "minio",
        "minio-init",
        "registry-migrate",
        "registry-a",
        "registry-b",
        "lb",
    ] {
        assert!(services.contains_key(name), "services.{name} missing");
        assert!(
            in_scale(name),
            "services.{name} is not in the scale profile"
        );
    }
    // `docker compose up` without a profile stays the one-process registry.
    assert!(
        !in_scale("registry"),
        "the embedded default must not need a profile"
    );

    let (a, b) = (
        &doc["services"]["registry-a"],
        &doc["services"]["registry-b"],
    );
    for key in [
        "TRANSAM_DATABASE_URL",
        "TRANSAM_BLOB_STORE",
        "AWS_ENDPOINT_URL",
    ] {
        assert_eq!(env_of(a, key), env_of(b, key), "replicas differ in {key}");
    }
    assert!(env_of(a, "TRANSAM_DATABASE_URL").starts_with("postgres://"));
    assert!(env_of(a, "TRANSAM_DATABASE_URL").contains("@postgres:5432/"));
    assert!(env_of(a, "TRANSAM_BLOB_STORE").starts_with("s3://"));
    assert!(env_of(a, "AWS_ENDPOINT_URL").starts_with("http://minio:9000"));
    let migrate = &doc["services"]["registry-migrate"];
    assert_eq!(
        env_of(migrate, "TRANSAM_DATABASE_URL"),
        env_of(a, "TRANSAM_DATABASE_URL")
    );
    let port = env_of(a, "TRANSAM_BIND").rsplit(':').next().unwrap();

    // The bucket the replicas name is the one minio-init creates.
    let bucket = env_of(a, "TRANSAM_BLOB_STORE")["s3://".len()..]
        .split('/')
        .next()
        .unwrap();
    let init = doc["services"]["minio-init"]["command"][0]
        .as_str()
        .unwrap();
    assert!(init.contains(&format!("store/{bucket}")), "{init}");

    // nginx.conf, as mounted by the lb service, proxies to exactly the two replicas.
    let lb = &doc["services"]["lb"];
    let mount = lb["volumes"][0].as_str().unwrap();
    let conf_path = mount.split(':').next().unwrap();
    let conf = std::fs::read_to_string(
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/..")).join(conf_path),
    )
    .unwrap();
    let upstreams: Vec<&str> = conf
        .lines()
        .map(str::trim)
        // `server HOST:PORT …;` in the upstream block, not the `server {` block.
        .filter(|l| l.ends_with(';'))
        .filter_map(|l| l.strip_prefix("server "))
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert_eq!(
        upstreams,
        [format!("registry-a:{port}"), format!("registry-b:{port}")]
    );
    assert!(
        conf.contains("client_max_body_size 0;"),
        "nginx must not cap bodies"
    );
    let published = lb["ports"][0].as_str().unwrap();
    let listen = published.rsplit(':').next().unwrap();
    assert!(conf.contains(&format!("listen {listen};")), "{published}");
}

/// docker-compose itself (Debian's `docker-compose` package) accepts the file, for the
/// default services and for the scale profile. Docker cannot run here; `config` needs no
/// daemon.
#[test]
fn docker_compose_config_accepts_the_file() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let run = |args: &[&str]| {
        let out = std::process::Command::new("docker-compose")
            .args(args)
            .current_dir(dir)
            .output()
            .expect(
                "docker-compose is not installed (apt-get install docker-compose; .ci/test does)",
            );
        assert!(
            out.status.success(),
            "docker-compose {args:?} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let services = run(&["config", "--services"]);
    for name in ["registry", "cell"] {
        assert!(services.lines().any(|l| l == name), "{services}");
    }
    let config = run(&["--profile", "scale", "config"]);
    let resolved: Value = yaml_serde::from_str(&config).unwrap();
    for name in ["postgres", "minio", "registry-a", "registry-b", "lb"] {
        assert!(
            resolved["services"][name].is_mapping(),
            "{name} missing from the resolved scale profile"
        );
    }
    // The anchors resolved: replica b carries a's environment.
    assert_eq!(
        resolved["services"]["registry-b"]["environment"]["TRANSAM_BLOB_STORE"],
        resolved["services"]["registry-a"]["environment"]["TRANSAM_BLOB_STORE"]
    );
}
