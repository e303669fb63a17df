-- Token lifecycle (issue 15): an optional expiry and the last authenticated use, both unix
-- milliseconds like the other times (NULL: never expires / never used). BIGINT so that
-- the same statements suit PostgreSQL, where INTEGER is 32 bits; in SQLite it is an
-- INTEGER column. `last_used_at` is written at most once a minute per token.
ALTER TABLE tokens ADD COLUMN expires_at BIGINT;
ALTER TABLE tokens ADD COLUMN last_used_at BIGINT;
