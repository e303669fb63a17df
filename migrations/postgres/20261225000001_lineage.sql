-- Lineage (issue 36), for PostgreSQL (see ../20261225000001_lineage.sql).

ALTER TABLE models ADD COLUMN kind TEXT NOT NULL DEFAULT 'source'
    CHECK (kind IN ('source', 'aggregate'));
ALTER TABLE models ADD COLUMN depth BIGINT NOT NULL DEFAULT 0 CHECK (depth >= 0);

CREATE TABLE model_parents (
    child_id  BIGINT NOT NULL REFERENCES models (id),
    position  BIGINT NOT NULL CHECK (position >= 0),
    parent_id BIGINT NOT NULL REFERENCES models (id),
    PRIMARY KEY (child_id, position)
);
CREATE INDEX model_parents_by_parent ON model_parents (parent_id);

CREATE TABLE model_ancestors (
    descendant_id BIGINT NOT NULL REFERENCES models (id),
    ancestor_id   BIGINT NOT NULL REFERENCES models (id),
    depth         BIGINT NOT NULL CHECK (depth >= 1),
    PRIMARY KEY (descendant_id, ancestor_id)
);
CREATE INDEX model_ancestors_by_ancestor ON model_ancestors (ancestor_id);

CREATE INDEX run_sources_by_model ON run_sources (model_id);
