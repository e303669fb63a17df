-- A published model names the run that learned it (issue 36, item 3): a cell uploads its
-- session's final model as an aggregate with `POST /api/v1/models?cell=C&run=ID`.
--
-- NULL for sources and for aggregates uploaded without a run. A run is one session whose
-- final model is one model, so at most one model names a run: the unique index (NULLs do
-- not collide) is also how a run's record finds its `published_model`.
ALTER TABLE models ADD COLUMN run_id BIGINT REFERENCES runs (id);
CREATE UNIQUE INDEX models_by_run ON models (run_id);
