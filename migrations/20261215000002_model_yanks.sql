-- TRANS-AM registry schema: yanked models (issue 15).
-- A yanked model stays stored and downloadable by digest, so that old runs stay
-- reproducible, but listings and source selection leave it out unless asked for. Plain SQL
-- that PostgreSQL runs as well (BIGINT for unix milliseconds, no WITHOUT ROWID, no
-- AUTOINCREMENT).

-- The current yank of a model: one row while the model is yanked, none otherwise.
CREATE TABLE model_yanks (
    model_id  BIGINT NOT NULL PRIMARY KEY REFERENCES models (id),
    -- why, as the yanking token's holder wrote it (1 to 500 characters).
    reason    TEXT   NOT NULL,
    -- name of the token that yanked it.
    yanked_by TEXT   NOT NULL,
    yanked_at BIGINT NOT NULL -- unix milliseconds
);

-- Every yank and un-yank of a model, in order (append-only): who, when, why.
CREATE TABLE model_yank_events (
    model_id BIGINT  NOT NULL REFERENCES models (id),
    -- 1, 2, … per model, in the order the events happened.
    seq      INTEGER NOT NULL CHECK (seq >= 1),
    action   TEXT    NOT NULL CHECK (action IN ('yank', 'unyank')),
    -- the yank's reason; null for an un-yank.
    reason   TEXT    CHECK (action = 'unyank' OR reason IS NOT NULL),
    -- name of the token that did it.
    actor    TEXT    NOT NULL,
    at       BIGINT  NOT NULL, -- unix milliseconds
    PRIMARY KEY (model_id, seq)
);
