-- TRANS-AM registry schema, version 2: how a run's sources were chosen.
-- Optional per run: runs reported without a selection have no row here.

CREATE TABLE run_selections (
    run_id      INTEGER PRIMARY KEY REFERENCES runs (id),
    -- nearest: closest φ; best-fit: lowest one-step prediction error on the target's first
    -- (random-action) episode; explicit: digests chosen by hand.
    method      TEXT    NOT NULL CHECK (method IN ('nearest', 'best-fit', 'explicit')),
    -- best-fit only: seed of that episode and the number of transitions it had.
    seed        INTEGER,
    transitions INTEGER CHECK (transitions IS NULL OR transitions >= 1)
);

-- Every candidate the selection considered, best first (rank 1, 2, … consecutive).
CREATE TABLE run_selection_candidates (
    run_id         INTEGER NOT NULL REFERENCES run_selections (run_id),
    rank           INTEGER NOT NULL CHECK (rank >= 1),
    model_id       INTEGER NOT NULL REFERENCES models (id),
    -- best-fit only: mean squared one-step error of the candidate on that episode.
    one_step_error REAL    CHECK (one_step_error IS NULL OR one_step_error >= 0),
    PRIMARY KEY (run_id, rank),
    UNIQUE (run_id, model_id)
) WITHOUT ROWID;
