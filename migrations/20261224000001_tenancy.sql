-- Tenancy (issue 38): a token acts for one principal, and every write is on the record.
--
-- `tokens.principal` is the line or cell a token acts for; tokens minted before it act for
-- their name (which is what `--name` meant then). SQLite cannot add a NOT NULL column
-- without a default, so the default '' stands for "not set" only until the UPDATE below;
-- the registry never writes it (a principal is 1 to 100 printable characters).
ALTER TABLE tokens ADD COLUMN principal TEXT NOT NULL DEFAULT '';
UPDATE tokens SET principal = name;

-- The audit log: one row per successful write and per ownership refusal, appended in the
-- write's own transaction (a refusal's row commits on its own). No statement of the
-- registry updates or deletes a row of it.
CREATE TABLE audit_log (
    id          INTEGER PRIMARY KEY,
    at          BIGINT  NOT NULL, -- unix milliseconds
    -- the token that made the request; null for the command line (`transam-registry token …`).
    token_id    BIGINT,
    -- the principal the token acts for (`cli` for the command line).
    principal   TEXT    NOT NULL,
    -- e.g. model.upload, model.patch, model.yank, run.complete, token.create.
    action      TEXT    NOT NULL,
    -- model, alias, run or token.
    object_kind TEXT    NOT NULL,
    -- the model's digest, the alias, the run id or the token id.
    object      TEXT    NOT NULL,
    outcome     TEXT    NOT NULL CHECK (outcome IN ('ok', 'refused')),
    -- the request's x-request-id; null for the command line.
    request_id  TEXT,
    detail      TEXT    NOT NULL DEFAULT ''
);
CREATE INDEX audit_log_object ON audit_log (object, id);
CREATE INDEX audit_log_principal ON audit_log (principal, id);
