//! What the OpenAPI document says beyond the Rust types: the value rules the handlers
//! enforce (lengths, ranges, patterns, enums), the refusals every operation can answer
//! with, examples, and links from a created resource to the operations on it.
//!
//! The rules are one table here, applied to the generated document, so that the contract
//! is readable in one place. Both directions are checked by schemathesis
//! (`server/tests/contract.rs`): a request the document allows must not be refused for
//! its values, and one it forbids must be refused. Rules that span fields or need the
//! database (a run's θ_agg has K + 1 rows; a source must be a registered model; a model
//! file must pass the strict reader) cannot be JSON Schema; those operations document
//! their 422 and the test allows it there only (see the test's schemathesis.toml).

use serde_json::{Value, json};
use transam_registry_api::runs::{METHODS, SELECTION_METHODS};

use crate::auth::Scope;
use crate::ownership::Action;
use crate::pagination::{MAX_PAGE_LIMIT, PAGE_TOKEN_PATTERN};

/// A model reference: a digest, or an alias (`[a-z][a-z0-9_-]{0,63}`; one that reads as
/// 64 hex digits is a digest).
const REF: &str = "^([0-9a-f]{64}|[a-z][a-z0-9_-]{0,63})$";
const DIGEST: &str = "^[0-9a-f]{64}$";
const ALIAS: &str = "^(?![0-9a-f]{64}$)[a-z][a-z0-9_-]{0,63}$";
const TAG: &str = "^[A-Za-z0-9][A-Za-z0-9._:-]{0,63}$";
/// The `tags` query of an upload: 1 to 32 tags, comma-separated, nothing else.
const TAG_LIST: &str =
    "^([A-Za-z0-9][A-Za-z0-9._:-]{0,63}(,[A-Za-z0-9][A-Za-z0-9._:-]{0,63}){0,31})?$";
/// No control character (Rust's `char::is_control`: Unicode Cc).
const NO_CONTROL: &str = "^[^\\x00-\\x1f\\x7f-\\x9f]*$";
/// No control character and at least one that is not white space (`str::trim` would not
/// leave it empty; the class spells Rust's `char::is_whitespace` beyond the controls).
const VISIBLE_TEXT: &str = "^[^\\x00-\\x1f\\x7f-\\x9f]*[^\\x00-\\x20\\x7f-\\xa0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000][^\\x00-\\x1f\\x7f-\\x9f]*$";

/// Where a rule goes: a query or path parameter (of every operation that has it, or of
/// one operation by id), or a place below `components/schemas`.
enum At {
    Param(&'static str),
    ParamOf(&'static str, &'static str),
    Schema(&'static str),
}

#[rustfmt::skip]
fn rules() -> Vec<(At, Value)> {
    use At::*;
    let text = |max: u32| json!({"pattern": VISIBLE_TEXT, "minLength": 1, "maxLength": max});
    let scopes: Vec<&str> = Scope::ALL.iter().map(|s| s.as_str()).collect();
    let actions: Vec<&str> = Action::ALL.iter().map(|a| a.as_str()).collect();
    vec![
        (Param("limit"), json!({"minimum": 1, "maximum": MAX_PAGE_LIMIT, "default": 50})),
        (Param("page_token"), json!({"pattern": PAGE_TOKEN_PATTERN})),
        (Param("ref"), json!({"pattern": REF})),
        (ParamOf("yank_model", "ref"), json!({"pattern": DIGEST})),
        (ParamOf("unyank_model", "ref"), json!({"pattern": DIGEST})),
        (Param("tag"), json!({"pattern": TAG})),
        // The web view's filter form sends empty fields, which mean "no filter".
        (ParamOf("index", "tag"), json!({"pattern": format!("^$|{TAG}")})),
        (ParamOf("index", "page_token"), json!({"pattern": format!("^$|{PAGE_TOKEN_PATTERN}")})),
        (ParamOf("index", "phi_min"), json!({"type": ["number", "string"], "pattern": "^$"})),
        (ParamOf("index", "phi_max"), json!({"type": ["number", "string"], "pattern": "^$"})),
        (ParamOf("index", "state_dim"), json!({"type": ["integer", "string"], "pattern": "^$"})),
        (ParamOf("index", "action_dim"), json!({"type": ["integer", "string"], "pattern": "^$"})),
        (ParamOf("index", "ensemble_size"), json!({"type": ["integer", "string"], "pattern": "^$"})),
        (ParamOf("index", "include_yanked"), json!({"type": ["boolean", "string"], "pattern": "^$"})),
        (ParamOf("index", "limit"), json!({"type": ["integer", "string"], "pattern": "^$"})),
        (ParamOf("upload_model", "cell"), text(100)),
        (ParamOf("upload_model", "description"), json!({"maxLength": 4096})),
        (ParamOf("upload_model", "tags"), json!({"pattern": TAG_LIST})),
        (ParamOf("list_runs", "method"), json!({"enum": METHODS})),
        (ParamOf("list_runs", "status"), json!({"enum": ["running", "completed"]})),
        (Schema("CreateRun/properties/target_cell"), text(100)),
        (Schema("CreateRun/properties/method"), json!({"enum": METHODS})),
        (Schema("CreateRun/properties/client_version"), json!({"minLength": 1, "maxLength": 64})),
        (Schema("CreateRun/properties/state_dim"), json!({"minimum": 1, "maximum": 4096})),
        (Schema("CreateRun/properties/sources"), json!({"maxItems": 64, "uniqueItems": true})),
        (Schema("CreateRun/properties/sources/items"), json!({"pattern": DIGEST})),
        (Schema("Instance/properties/driver"), json!({"minLength": 1, "maxLength": 64})),
        (Schema("SourceSelection/properties/method"), json!({"enum": SELECTION_METHODS})),
        (Schema("SourceSelection/properties/seed"), json!({"maximum": i64::MAX})),
        (Schema("SourceSelection/properties/candidates"), json!({"maxItems": 1000})),
        (Schema("SelectionCandidate/properties/rank"), json!({"minimum": 1})),
        (Schema("SelectionCandidate/properties/digest"), json!({"pattern": DIGEST})),
        (Schema("SelectionCandidate/properties/one_step_error"), json!({"minimum": 0})),
        (Schema("Episode/properties/index"), json!({"minimum": 1})),
        (Schema("CompleteRun/properties/first_success"), json!({"minimum": 1})),
        (Schema("ModelPatch/properties/description"), json!({"maxLength": 4096})),
        (Schema("ModelPatch/properties/tags"), json!({"maxItems": 32})),
        (Schema("ModelPatch/properties/tags/items"), json!({"pattern": TAG})),
        (Schema("ModelPatch/properties/aliases"), json!({"maxItems": 32})),
        (Schema("ModelPatch/properties/aliases/items"), json!({"pattern": ALIAS})),
        (Schema("YankRequest/properties/reason"), text(500)),
        (Schema("CreateToken/properties/name"), json!({"pattern": NO_CONTROL, "minLength": 1, "maxLength": 100})),
        (Schema("CreateToken/properties/principal"), json!({"pattern": NO_CONTROL, "minLength": 1, "maxLength": 100})),
        (ParamOf("list_audit", "action"), json!({"enum": actions})),
        (Schema("CreateToken/properties/scopes"), json!({"minItems": 1})),
        (Schema("CreateToken/properties/scopes/items"), json!({"enum": scopes})),
        (Schema("CreateToken/properties/expires_at"), json!({"format": "date-time"})),
        // Examples: the examples phase sends them, and a reader can copy them.
        (Schema("CreateRun"), json!({"example": {"target_cell": "line-9", "instance": {"driver": "sim", "phi": 0.3}, "sources": [], "method": "scratch", "client_version": "transam 0.1.0", "state_dim": 8}})),
        (Schema("Episode"), json!({"example": {"index": 1, "return": -12.5, "success": false, "steps": 20}})),
        (Schema("CompleteRun"), json!({"example": {"theta_agg": [[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]], "row_labels": ["aux"]}})),
        (Schema("ModelPatch"), json!({"example": {"description": "retrained at 40 °C", "tags": ["sim", "peg"]}})),
        (Schema("YankRequest"), json!({"example": {"reason": "trained on a miscalibrated force sensor"}})),
        (Schema("CreateToken"), json!({"example": {"principal": "cell-12", "scopes": ["models:read", "runs:write"], "expires_in_seconds": 2_592_000}})),
    ]
}

/// Links from what an operation's response names to the operations on it:
/// (operation, status, link name, target operation, target parameter, value expression).
#[rustfmt::skip]
const LINKS: &[(&str, &str, &str, &str, &str, &str)] = &[
    ("create_run", "201", "GetRun", "get_run", "id", "$response.body#/id"),
    ("create_run", "201", "AppendEpisode", "append_episode", "id", "$response.body#/id"),
    ("create_run", "201", "CompleteRun", "complete_run", "id", "$response.body#/id"),
    ("create_run", "201", "RunPage", "run_page", "id", "$response.body#/id"),
    ("list_runs", "200", "GetFirstRun", "get_run", "id", "$response.body#/runs/0/id"),
    ("list_runs", "200", "AppendToFirstRun", "append_episode", "id", "$response.body#/runs/0/id"),
    ("list_runs", "200", "CompleteFirstRun", "complete_run", "id", "$response.body#/runs/0/id"),
    ("list_models", "200", "GetFirstModel", "get_model", "ref", "$response.body#/models/0/digest"),
    ("list_models", "200", "DownloadFirstModel", "download_model", "ref", "$response.body#/models/0/digest"),
    ("list_models", "200", "PatchFirstModel", "patch_model", "ref", "$response.body#/models/0/digest"),
    ("list_models", "200", "YankFirstModel", "yank_model", "ref", "$response.body#/models/0/digest"),
    ("list_models", "200", "UnyankFirstModel", "unyank_model", "ref", "$response.body#/models/0/digest"),
    ("list_models", "200", "FirstModelLineage", "model_lineage", "ref", "$response.body#/models/0/digest"),
    ("list_models", "200", "FirstModelYanks", "yank_history", "ref", "$response.body#/models/0/digest"),
    ("list_models", "200", "FirstModelPage", "model_page", "ref", "$response.body#/models/0/digest"),
    ("create_token", "201", "RevokeToken", "revoke_token", "id", "$response.body#/id"),
];

/// Applies the rules, the refusals and the links to the generated document. Panics if a
/// rule names a place the document does not have (a renamed field must not silently lose
/// its rule); `contract_rules_all_land` runs this in the unit tests.
pub fn apply(doc: &mut Value) {
    fix_unsigned(doc);
    for (at, rule) in rules() {
        let mut hit = false;
        match at {
            At::Param(name) => each_param(doc, None, name, |s| merge(s, &rule, &mut hit)),
            At::ParamOf(op, name) => each_param(doc, Some(op), name, |s| merge(s, &rule, &mut hit)),
            At::Schema(path) => {
                let pointer = format!("/components/schemas/{path}");
                if let Some(s) = doc.pointer_mut(&pointer) {
                    merge(s, &rule, &mut hit);
                }
            }
        }
        assert!(hit, "contract rule for a place the document lacks: {rule}");
    }
    for op in operations(doc) {
        document_refusals(op);
    }
    for &(from, status, name, to, param, expr) in LINKS {
        let op = operations(doc)
            .find(|op| op["operationId"] == from)
            .unwrap_or_else(|| panic!("contract link from unknown operation {from}"));
        let response = op["responses"].get_mut(status).unwrap_or_else(|| {
            panic!("contract link from {from} {status}, which is not documented")
        });
        response["links"][name] = json!({"operationId": to, "parameters": {param: expr}});
    }
}

/// utoipa writes `u32`/`u64` as `int32`/`int64` with `minimum: 0`, whose formats stop at
/// 2^31 − 1 and 2^63 − 1: state the real range instead.
fn fix_unsigned(v: &mut Value) {
    match v {
        Value::Object(map) => {
            let unsigned = map.get("minimum") == Some(&json!(0));
            let max = match map.get("format").and_then(Value::as_str) {
                Some("int32") if unsigned => Some(json!(u32::MAX)),
                Some("int64") if unsigned => Some(json!(u64::MAX)),
                _ => None,
            };
            if let Some(max) = max {
                map.remove("format");
                map.insert("maximum".into(), max);
            }
            map.values_mut().for_each(fix_unsigned);
        }
        Value::Array(items) => items.iter_mut().for_each(fix_unsigned),
        _ => {}
    }
}

fn merge(target: &mut Value, rule: &Value, hit: &mut bool) {
    if let (Some(t), Some(r)) = (target.as_object_mut(), rule.as_object()) {
        for (k, v) in r {
            t.insert(k.clone(), v.clone());
        }
        *hit = true;
    }
}

const METHOD_NAMES: [&str; 8] = [
    "get", "put", "post", "delete", "options", "head", "patch", "trace",
];

fn operations(doc: &mut Value) -> impl Iterator<Item = &mut Value> {
    doc["paths"]
        .as_object_mut()
        .into_iter()
        .flat_map(|paths| paths.values_mut())
        .flat_map(|item| {
            item.as_object_mut()
                .into_iter()
                .flat_map(|ops| ops.iter_mut())
                .filter(|(m, _)| METHOD_NAMES.contains(&m.as_str()))
                .map(|(_, op)| op)
        })
}

fn each_param(doc: &mut Value, op_id: Option<&str>, name: &str, mut f: impl FnMut(&mut Value)) {
    for op in operations(doc) {
        if op_id.is_some_and(|id| op["operationId"] != id) {
            continue;
        }
        let params = op.get_mut("parameters").and_then(Value::as_array_mut);
        for p in params.into_iter().flatten() {
            if p["name"] == name && p["in"] != "header" {
                f(&mut p["schema"]);
            }
        }
    }
}

/// The refusals any operation can answer with beyond its own: 503 (a store is down), 400
/// when it has parameters
/// or a body (unparsable values, or values outside the rules), and for a body 413 (over
/// `--max-body-bytes`) and, for JSON bodies, 415 (another content type) and 422 (JSON of
/// the wrong shape).
fn document_refusals(op: &mut Value) {
    let has_params = op
        .get("parameters")
        .and_then(Value::as_array)
        .is_some_and(|p| !p.is_empty());
    let has_body = op.get("requestBody").is_some();
    let json_body = op["requestBody"]["content"]
        .get("application/json")
        .is_some();
    let mut add = |status: &str, description: &str| {
        let responses = &mut op["responses"];
        if responses.get(status).is_none() {
            responses[status] = json!({
                "description": description,
                "content": {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}},
            });
        }
    };
    // Every operation reads or writes the database, and uploads and downloads the blob
    // store: with one of them down (a scale-out deployment's outage) it is a 503.
    add(
        "503",
        "The database or the blob store does not answer (`database-unavailable`, `blob-store-unavailable`; `field` names it); retry later",
    );
    if has_params || has_body {
        add(
            "400",
            "A path, query or body value that does not parse or breaks the documented rules (`invalid-request`, `invalid-field`; `field` names it)",
        );
    }
    if has_body {
        add(
            "413",
            "The body is larger than `--max-body-bytes` (`payload-too-large`)",
        );
    }
    if json_body {
        add(
            "415",
            "The body is not `Content-Type: application/json` (`unsupported-media-type`)",
        );
        add(
            "422",
            "The JSON body does not have the documented shape, or breaks a rule that spans fields (`invalid-request`, `invalid-field`)",
        );
    }
}
