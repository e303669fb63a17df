-- TRANS-AM registry schema, version 2, for PostgreSQL (see ../20261214000002_run_selection.sql).

CREATE TABLE run_selections (
    run_id      BIGINT PRIMARY KEY REFERENCES runs (id),
    method      TEXT   NOT NULL CHECK (method IN ('nearest', 'best-fit', 'explicit')),
    seed        BIGINT,
    transitions BIGINT CHECK (transitions IS NULL OR transitions >= 1)
);

CREATE TABLE run_selection_candidates (
    run_id         BIGINT           NOT NULL REFERENCES run_selections (run_id),
    rank           BIGINT           NOT NULL CHECK (rank >= 1),
    model_id       BIGINT           NOT NULL REFERENCES models (id),
    one_step_error DOUBLE PRECISION CHECK (one_step_error IS NULL OR one_step_error >= 0),
    PRIMARY KEY (run_id, rank),
    UNIQUE (run_id, model_id)
);
