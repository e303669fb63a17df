-- Yanked models (issue 15), for PostgreSQL (see ../20261215000002_model_yanks.sql).

CREATE TABLE model_yanks (
    model_id  BIGINT NOT NULL PRIMARY KEY REFERENCES models (id),
    reason    TEXT   NOT NULL,
    yanked_by TEXT   NOT NULL,
    yanked_at BIGINT NOT NULL
);

CREATE TABLE model_yank_events (
    model_id BIGINT NOT NULL REFERENCES models (id),
    seq      BIGINT NOT NULL CHECK (seq >= 1),
    action   TEXT   NOT NULL CHECK (action IN ('yank', 'unyank')),
    reason   TEXT   CHECK (action = 'unyank' OR reason IS NOT NULL),
    actor    TEXT   NOT NULL,
    at       BIGINT NOT NULL,
    PRIMARY KEY (model_id, seq)
);
