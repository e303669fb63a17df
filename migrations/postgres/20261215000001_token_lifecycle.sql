-- Token lifecycle (issue 15), for PostgreSQL (see ../20261215000001_token_lifecycle.sql).
ALTER TABLE tokens ADD COLUMN expires_at BIGINT;
ALTER TABLE tokens ADD COLUMN last_used_at BIGINT;
