-- TRANS-AM registry schema, version 1.
-- Models are immutable and content-addressed; only description, tags and aliases change.

CREATE TABLE tokens (
    id          INTEGER PRIMARY KEY,
    name        TEXT    NOT NULL,
    -- lowercase hex sha256 of the whole bearer token; the token itself is never stored.
    token_hash  TEXT    NOT NULL UNIQUE,
    -- space-separated scopes, e.g. "models:read runs:write".
    scopes      TEXT    NOT NULL,
    created_at  INTEGER NOT NULL, -- unix milliseconds
    revoked_at  INTEGER
);

CREATE TABLE models (
    -- Keyset pagination key (insertion order).
    id            INTEGER PRIMARY KEY,
    -- lowercase hex sha256 of the file bytes.
    digest        TEXT    NOT NULL UNIQUE,
    size_bytes    INTEGER NOT NULL,
    cell          TEXT    NOT NULL,
    description   TEXT    NOT NULL DEFAULT '',
    driver        TEXT    NOT NULL,
    phi           REAL    NOT NULL,
    state_dim     INTEGER NOT NULL,
    action_dim    INTEGER NOT NULL,
    -- hidden layer widths, comma-separated ("200,200").
    hidden        TEXT    NOT NULL,
    ensemble_size INTEGER NOT NULL,
    -- the instance description {driver, phi, params} as JSON.
    environment   TEXT    NOT NULL,
    -- the file's raw __metadata__ map as JSON.
    metadata      TEXT    NOT NULL,
    uploaded_by   TEXT    NOT NULL,
    created_at    INTEGER NOT NULL
);
CREATE INDEX models_driver_phi ON models (driver, phi);
CREATE INDEX models_cell ON models (cell);

CREATE TABLE model_tags (
    model_id INTEGER NOT NULL REFERENCES models (id),
    tag      TEXT    NOT NULL,
    PRIMARY KEY (model_id, tag)
) WITHOUT ROWID;
CREATE INDEX model_tags_tag ON model_tags (tag, model_id);

-- An alias names exactly one model; setting it on another model moves it.
CREATE TABLE model_aliases (
    alias    TEXT    PRIMARY KEY,
    model_id INTEGER NOT NULL REFERENCES models (id)
) WITHOUT ROWID;
CREATE INDEX model_aliases_model ON model_aliases (model_id);

CREATE TABLE runs (
    id             INTEGER PRIMARY KEY,
    target_cell    TEXT    NOT NULL,
    driver         TEXT    NOT NULL,
    phi            REAL    NOT NULL,
    -- the target instance description as JSON.
    instance       TEXT    NOT NULL,
    method         TEXT    NOT NULL CHECK (method IN ('transam', 'no-aux', 'mean-agg', 'scratch')),
    client_version TEXT    NOT NULL,
    state_dim      INTEGER NOT NULL,
    status         TEXT    NOT NULL CHECK (status IN ('running', 'completed')),
    created_by     TEXT    NOT NULL,
    created_at     INTEGER NOT NULL,
    completed_at   INTEGER,
    -- set on completion: the (K+1)×D matrix and its K+1 row labels, as JSON arrays.
    theta_agg      TEXT,
    row_labels     TEXT,
    first_success  INTEGER
);
CREATE INDEX runs_target ON runs (driver, phi);

-- The sources of a run, in θ_agg row order.
CREATE TABLE run_sources (
    run_id   INTEGER NOT NULL REFERENCES runs (id),
    position INTEGER NOT NULL,
    model_id INTEGER NOT NULL REFERENCES models (id),
    PRIMARY KEY (run_id, position)
) WITHOUT ROWID;

CREATE TABLE run_episodes (
    run_id     INTEGER NOT NULL REFERENCES runs (id),
    idx        INTEGER NOT NULL, -- 1-based, consecutive
    ep_return  REAL    NOT NULL,
    success    INTEGER NOT NULL CHECK (success IN (0, 1)),
    steps      INTEGER NOT NULL,
    PRIMARY KEY (run_id, idx)
) WITHOUT ROWID;
