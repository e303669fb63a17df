-- Lineage (issue 36): a cell's learned model returns as an aggregate that names its
-- parents. Content addressing makes the parent graph acyclic: a child's digest covers its
-- parents' digests, so no model can be its own ancestor.
--
-- `models.kind` is `source` (format version 1, or 2 with kind source) or `aggregate`.
ALTER TABLE models ADD COLUMN kind TEXT NOT NULL DEFAULT 'source'
    CHECK (kind IN ('source', 'aggregate'));
-- Generations down to the sources: 0 for a source, 1 + the deepest parent's for an
-- aggregate (what a cell's planner evaluates grows with it).
ALTER TABLE models ADD COLUMN depth INTEGER NOT NULL DEFAULT 0 CHECK (depth >= 0);

-- An aggregate's parents, one row per row of θ_agg (`position` 0 … K - 1), each a
-- registered model. Written in the upload's transaction, never changed.
CREATE TABLE model_parents (
    child_id  BIGINT  NOT NULL REFERENCES models (id),
    position  INTEGER NOT NULL CHECK (position >= 0),
    parent_id BIGINT  NOT NULL REFERENCES models (id),
    PRIMARY KEY (child_id, position)
);
-- Descendants are found from the parent side.
CREATE INDEX model_parents_by_parent ON model_parents (parent_id);

-- The transitive closure of `model_parents`: one row per (descendant, ancestor), with the
-- fewest generations between them (1: a parent). Written in the upload's transaction from
-- the parents' own rows, so that a model's ancestors, its descendants and whether any
-- ancestor is yanked are plain indexed lookups, with no recursive query on a read.
CREATE TABLE model_ancestors (
    descendant_id BIGINT  NOT NULL REFERENCES models (id),
    ancestor_id   BIGINT  NOT NULL REFERENCES models (id),
    depth         INTEGER NOT NULL CHECK (depth >= 1),
    PRIMARY KEY (descendant_id, ancestor_id)
);
CREATE INDEX model_ancestors_by_ancestor ON model_ancestors (ancestor_id);

-- The runs that used a model as a source, for its page's transfer memory.
CREATE INDEX run_sources_by_model ON run_sources (model_id);
