//! An aggregate's parent closure: the aggregate, its parents, their parents and so on down
//! to sources, each fetched by the sha256 of its model file through a caller's function
//! (this crate does no I/O), verified against that digest, checked against its child, and
//! built into one [`TransAm`] that predicts what the model the file was written from
//! predicted (member m = parent k's member m mod E_k plus auxiliary member m).
//!
//! **Depth.** A source has depth 0, an aggregate 1 + the largest depth of its parents: an
//! aggregate of sources has depth 1, a cell's model built on another cell's has depth 2.
//! [`Closure::resolve`] takes a `max_depth` and refuses a deeper closure, naming the depth;
//! it stops fetching as soon as the limit is certainly exceeded.
//!
//! **No cycles.** A child's file lists its parents' digests, so its own digest covers them:
//! a model cannot be its own ancestor unless sha256 has a preimage cycle. Every fetched
//! parent is verified against its digest, so a fetch function cannot create one either.
//!
//! **Shared ancestors.** A model reached by two paths is fetched, verified and parsed once.
//! [`Closure::instantiate`] builds the nested [`TransAm`] the file was written from, with
//! one instance per path, so a shared ancestor is evaluated once per path: the reference.
//! [`Closure::model`] builds a [`ClosureModel`], which predicts the same bits and
//! evaluates each distinct model once per batch; the planner uses it.
//!
//! **Which evaluations a [`ClosureModel`] shares.** A row with member m of an aggregate
//! uses member m mod E_k of parent k, so the member a model of the closure is asked for is
//! a function of the root's member along each path: m ↦ (m mod E_a) mod E_b … A model
//! reached by two paths is evaluated once per *distinct routing*, a routing being that
//! function tabulated over the root's members 0..E (or "the member mean", which every
//! model below a mean batch or below a one-member model gets). Two paths through models of
//! the same ensemble sizes (the usual case: every cell trains E = 5) give the same table,
//! so the ancestor runs once; paths whose moduli differ give different members on some
//! rows, and evaluating the model once on the union of both routings would cost as much as
//! two runs while the outputs must stay the per-path ones, so it runs once per routing.
//! Tables are compared, not the batch's members: the plan (which evaluations exist, which
//! feeds which) is fixed when the model is built, so the cost of a call does not depend on
//! which members a batch happens to draw, and the closure model's own buffers (routings,
//! outputs) are sized by the row count alone: after the first call at a batch size it
//! allocates nothing beyond what its ensembles do (a member's buffer grows to the most
//! rows that member has had). A batch of member means has its own plan, where every
//! distinct model runs exactly once.
//!
//! Every evaluation (a source ensemble, or an aggregate's auxiliary ensemble) depends on
//! the batch's rows and its routing alone, so they all run in parallel; the weighted sums
//! then run bottom-up in post order, each exactly `TransAm::predict`'s arithmetic in its
//! order, so the bits are those of the nested model.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use rayon::prelude::*;
use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::dynamics::Batch;
use crate::ensemble::Ensemble;
use crate::format::{
    AggregateFile, AnyModelFile, FormatError, ModelMetadata, read_aggregate, read_any,
};
use crate::linalg::ensure_len;
use crate::params::EnsembleParams;
use crate::transam::{AggregationMode, TransAm, weighted_sum};
use crate::{Dynamics, ModelError};

/// The sha256 of `bytes` as 64 lowercase hex characters: how the registry addresses a
/// model file, and how an aggregate names its parents.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Why an aggregate could not be loaded with its parents.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LineageError {
    /// The aggregate itself breaks a rule of the format.
    #[error("the aggregate is not a valid aggregate file: {0}")]
    Aggregate(FormatError),
    /// A parent's file breaks a rule of the format.
    #[error("parent {digest} is not a valid model file: {error}")]
    InvalidParent { digest: String, error: FormatError },
    /// Parents the fetch function could not provide, every one found in the closure.
    #[error("{} parent model(s) missing: {}", .digests.len(), .digests.join(", "))]
    MissingParents { digests: Vec<String> },
    /// A fetched file whose sha256 is not the digest it was fetched by.
    #[error("parent {expected} was fetched, but the bytes have sha256 {actual}")]
    DigestMismatch { expected: String, actual: String },
    /// A parent whose dimensions or driver differ from its child's.
    #[error(
        "parent {parent} of {child} has {field} {parent_value}, but its child has {child_value}"
    )]
    ParentMismatch {
        child: String,
        parent: String,
        field: &'static str,
        parent_value: String,
        child_value: String,
    },
    /// The closure is deeper than the caller allows.
    #[error(
        "the parent closure has depth {depth}{}, more than max_depth {max_depth} (via {digest})",
        if *.at_least { " or more" } else { "" }
    )]
    TooDeep {
        depth: usize,
        /// The walk stopped at the limit, so the closure may be deeper still.
        at_least: bool,
        max_depth: usize,
        /// The aggregate at which the limit was exceeded.
        digest: String,
    },
    /// The models do not form a target model (should not happen for files the reader
    /// accepted).
    #[error("cannot build the target model: {0}")]
    Model(ModelError),
}

impl LineageError {
    /// A short, stable, machine-readable identifier, like [`FormatError::code`]; a format
    /// rule keeps its own code.
    pub fn code(&self) -> &'static str {
        match self {
            LineageError::Aggregate(e) | LineageError::InvalidParent { error: e, .. } => e.code(),
            LineageError::MissingParents { .. } => "missing_parents",
            LineageError::DigestMismatch { .. } => "parent_digest_mismatch",
            LineageError::ParentMismatch { .. } => "parent_mismatch",
            LineageError::TooDeep { .. } => "closure_too_deep",
            LineageError::Model(_) => "invalid_params",
        }
    }
}

/// A verified parent closure: every distinct model in it, parsed, by digest.
#[derive(Debug, Clone)]
pub struct Closure {
    root_digest: String,
    root: AggregateFile,
    models: BTreeMap<String, AnyModelFile>,
    depth: usize,
}

impl Closure {
    /// Reads the aggregate `bytes`, then fetches its closure breadth first: `fetch(digest)`
    /// returns a parent's file bytes, or `None` if it does not have them. Each parent is
    /// verified against its digest, read by the strict reader and checked against its
    /// child (state dimension, action dimension, driver). Every missing parent the walk
    /// finds is named in one [`LineageError::MissingParents`].
    pub fn resolve<F>(bytes: &[u8], mut fetch: F, max_depth: usize) -> Result<Closure, LineageError>
    where
        F: FnMut(&str) -> Option<Vec<u8>>,
    {
        let root = read_aggregate(bytes).map_err(LineageError::Aggregate)?;
        let root_digest = sha256_hex(bytes);
        if max_depth == 0 {
            return Err(too_deep(1, true, max_depth, &root_digest));
        }
        let mut models: BTreeMap<String, AnyModelFile> = BTreeMap::new();
        let mut missing = Vec::new();
        // Parents one generation further down, with the child that named them first.
        let mut level: Vec<(String, String, ModelMetadata)> = child_edges(&root_digest, &root);
        // Generations below the root of `level`'s models.
        let mut generation = 1;
        // A parent reached again through another child is not checked against that child:
        // each model matches the child it was first reached from, so by induction from the
        // root every model in the closure has the root's dimensions and driver.
        let mut queued: BTreeSet<String> = level.iter().map(|(p, _, _)| p.clone()).collect();
        while !level.is_empty() {
            let mut next = Vec::new();
            for (digest, child, child_meta) in level {
                let Some(bytes) = fetch(&digest) else {
                    missing.push(digest);
                    continue;
                };
                let actual = sha256_hex(&bytes);
                if actual != digest {
                    return Err(LineageError::DigestMismatch {
                        expected: digest,
                        actual,
                    });
                }
                let file = read_any(&bytes).map_err(|error| LineageError::InvalidParent {
                    digest: digest.clone(),
                    error,
                })?;
                check_parent(&child, &child_meta, &digest, file.metadata())?;
                if let AnyModelFile::Aggregate(aggregate) = &file {
                    // An aggregate `generation` below the root: the root's depth is at
                    // least generation + 1.
                    if generation + 1 > max_depth {
                        return Err(too_deep(generation + 1, true, max_depth, &digest));
                    }
                    for edge in child_edges(&digest, aggregate) {
                        if queued.insert(edge.0.clone()) {
                            next.push(edge);
                        }
                    }
                }
                models.insert(digest, file);
            }
            level = next;
            generation += 1;
        }
        if !missing.is_empty() {
            return Err(LineageError::MissingParents { digests: missing });
        }
        let mut closure = Closure {
            root_digest,
            root,
            models,
            depth: 0,
        };
        // Every aggregate in the closure is fewer than max_depth generations below the
        // root, but a longer path through a shared ancestor can still be too deep.
        closure.depth = closure.depth_of_root();
        if closure.depth > max_depth {
            let digest = closure.root_digest.clone();
            return Err(too_deep(closure.depth, false, max_depth, &digest));
        }
        Ok(closure)
    }

    /// The aggregate's depth: 1 + the largest depth of its parents (a source's is 0).
    pub fn depth(&self) -> usize {
        self.depth
    }

    /// The sha256 of the aggregate's own file.
    pub fn root_digest(&self) -> &str {
        &self.root_digest
    }

    /// The aggregate's file.
    pub fn root(&self) -> &AggregateFile {
        &self.root
    }

    /// Every distinct model below the aggregate, by digest.
    pub fn models(&self) -> &BTreeMap<String, AnyModelFile> {
        &self.models
    }

    /// A fresh target model of the aggregate (each session owns its instance): each
    /// parent built recursively (as deep as [`Closure::depth`], which `resolve` bounded),
    /// in θ row order.
    pub fn instantiate(&self) -> Result<TransAm, LineageError> {
        self.build(&self.root)
    }

    /// A fresh target model of the aggregate that predicts what [`Closure::instantiate`]'s
    /// does, bit for bit, evaluating each distinct model of the closure once per batch
    /// (once per distinct routing, see the module doc).
    pub fn model(&self) -> Result<ClosureModel, LineageError> {
        ClosureModel::new(self)
    }

    fn build(&self, file: &AggregateFile) -> Result<TransAm, LineageError> {
        let mut sources: Vec<Box<dyn Dynamics + Send>> = Vec::with_capacity(file.parents.len());
        for digest in &file.parents {
            // `resolve` fetched every parent of every aggregate it kept.
            let source: Box<dyn Dynamics + Send> = match self.models.get(digest) {
                Some(AnyModelFile::Source(source)) => Box::new(
                    Ensemble::from_params(source.params.clone()).map_err(LineageError::Model)?,
                ),
                Some(AnyModelFile::Aggregate(parent)) => Box::new(self.build(parent)?),
                None => {
                    return Err(LineageError::MissingParents {
                        digests: vec![digest.clone()],
                    });
                }
            };
            sources.push(source);
        }
        let aux = Ensemble::from_params(file.aux.clone()).map_err(LineageError::Model)?;
        TransAm::from_parts(sources, file.mode, file.weights.clone(), aux)
            .map_err(LineageError::Model)
    }

    /// The root's depth, bottom-up with an explicit stack: `resolve` bounds how far below
    /// the root each aggregate first appears, not the longest path, and a long chain of
    /// shared ancestors must not overflow the call stack.
    fn depth_of_root(&self) -> usize {
        let mut heights: BTreeMap<&str, usize> = BTreeMap::new();
        // (digest, file, whether its parents are already done).
        let mut stack = vec![(self.root_digest.as_str(), &self.root, false)];
        while let Some((digest, file, parents_done)) = stack.pop() {
            if parents_done {
                let deepest = file
                    .parents
                    .iter()
                    .map(|p| heights.get(p.as_str()).copied().unwrap_or(0))
                    .max()
                    .unwrap_or(0);
                heights.insert(digest, deepest + 1);
                continue;
            }
            if heights.contains_key(digest) {
                continue;
            }
            // Popped after every parent pushed here, so those heights are known by then.
            stack.push((digest, file, true));
            for parent in &file.parents {
                if let Some(AnyModelFile::Aggregate(p)) = self.models.get(parent)
                    && !heights.contains_key(parent.as_str())
                {
                    stack.push((parent.as_str(), p, false));
                }
            }
        }
        heights.get(self.root_digest.as_str()).copied().unwrap_or(1)
    }
}

/// A model of the closure, once: a source ensemble or an aggregate over other nodes.
struct Node {
    digest: String,
    kind: NodeKind,
    /// The members a row may ask this model for (its [`TransAm`]'s `ensemble_size`).
    ensemble_size: usize,
}

enum NodeKind {
    Source(EnsembleParams),
    Aggregate {
        mode: AggregationMode,
        /// θ_agg, `(K + 1) × D` row-major.
        weights: Vec<f32>,
        aux: EnsembleParams,
        /// Node indices, θ row order.
        parents: Vec<usize>,
    },
}

/// One evaluation of a plan: a node on one routing of the batch's rows, with its own
/// instance and buffers (evaluations run in parallel).
struct Evaluation {
    node: usize,
    /// The node's member for each root member; `None`: the member mean (empty members).
    table: Option<Vec<u32>>,
    /// Evaluations of the node's parents, θ row order (empty for a source).
    parents: Vec<usize>,
    /// The source ensemble, or the aggregate's auxiliary ensemble (none without one).
    ensemble: Option<Ensemble>,
    is_source: bool,
    /// This call's member per row.
    routing: Vec<u32>,
    /// A source's predicted next states, or an aggregate's auxiliary deltas (`n × D`).
    raw: Vec<f32>,
    /// An aggregate's predicted next states (`n × D`; the root's go to the caller).
    out: Vec<f32>,
    /// Predictions completed.
    runs: u64,
}

impl Evaluation {
    /// Runs the ensemble on the batch with this evaluation's routing.
    fn evaluate(&mut self, batch: Batch<'_>, len: usize) -> Result<(), ModelError> {
        let Some(ensemble) = &mut self.ensemble else {
            return Ok(());
        };
        let members: &[u32] = match &self.table {
            None => &[],
            Some(table) => {
                self.routing.clear();
                // Members were checked against the root's size, the tables' length.
                self.routing
                    .extend(batch.members.iter().map(|&m| table[m as usize]));
                &self.routing
            }
        };
        ensure_len(&mut self.raw, len);
        let raw = &mut self.raw[..len];
        let batch = batch.with_members(members);
        if self.is_source {
            ensemble.predict(batch, raw)?;
            self.runs += 1;
        } else {
            ensemble.predict_deltas(batch, raw)?;
        }
        Ok(())
    }

    /// What a child aggregates: a source's next states or an aggregate's.
    fn output(&self, len: usize) -> &[f32] {
        if self.is_source {
            &self.raw[..len]
        } else {
            &self.out[..len]
        }
    }
}

/// The target model of an aggregate with its whole parent closure, predicting bit for bit
/// what [`Closure::instantiate`]'s nested [`TransAm`] predicts, with each distinct model
/// evaluated once per batch (per distinct routing: the module doc says which). Built by
/// [`Closure::model`]; frozen (it predicts, it does not train).
pub struct ClosureModel {
    state_dim: usize,
    action_dim: usize,
    nodes: Vec<Node>,
    /// Post order (parents before children), the root last: for batches with members.
    member_plan: Vec<Evaluation>,
    /// The same for member-mean batches: one evaluation per node.
    mean_plan: Vec<Evaluation>,
}

impl std::fmt::Debug for ClosureModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClosureModel")
            .field("models", &self.nodes.len())
            .field("member_evaluations", &self.member_plan.len())
            .field("mean_evaluations", &self.mean_plan.len())
            .finish_non_exhaustive()
    }
}

impl ClosureModel {
    fn new(closure: &Closure) -> Result<Self, LineageError> {
        let mut nodes = Vec::new();
        let mut index = HashMap::new();
        let root = add_aggregate(
            closure,
            &closure.root_digest,
            &closure.root,
            &mut nodes,
            &mut index,
        )?;
        let root_size = nodes[root].ensemble_size as u32;
        let mut member_plan = Vec::new();
        plan(
            &nodes,
            root,
            Some((0..root_size).collect()),
            &mut member_plan,
            &mut HashMap::new(),
        )?;
        let mut mean_plan = Vec::new();
        plan(&nodes, root, None, &mut mean_plan, &mut HashMap::new())?;
        Ok(ClosureModel {
            state_dim: closure.root.aux.state_dim,
            action_dim: closure.root.aux.action_dim,
            nodes,
            member_plan,
            mean_plan,
        })
    }

    /// How many predictions of the model with sha256 `digest` this instance has computed
    /// (a source's ensemble run, an aggregate's weighted sum): once per batch for each
    /// distinct routing it is asked for. `None` if the model is not in the closure.
    pub fn evaluations(&self, digest: &str) -> Option<u64> {
        let node = self.nodes.iter().position(|n| n.digest == digest)?;
        Some(
            self.member_plan
                .iter()
                .chain(&self.mean_plan)
                .filter(|e| e.node == node)
                .map(|e| e.runs)
                .sum(),
        )
    }

    /// Predictions computed per call: for batches with members, or of member means (then
    /// one per distinct model of the closure, the aggregate included).
    pub fn evaluations_per_call(&self, with_members: bool) -> usize {
        if with_members {
            self.member_plan.len()
        } else {
            self.mean_plan.len()
        }
    }
}

/// Adds the aggregate `file` (and, first, every parent not added yet) to `nodes`.
fn add_aggregate(
    closure: &Closure,
    digest: &str,
    file: &AggregateFile,
    nodes: &mut Vec<Node>,
    index: &mut HashMap<String, usize>,
) -> Result<usize, LineageError> {
    let mut parents = Vec::with_capacity(file.parents.len());
    for parent in &file.parents {
        let i = match index.get(parent) {
            Some(&i) => i,
            None => match closure.models.get(parent) {
                Some(AnyModelFile::Source(source)) => {
                    let i = nodes.len();
                    nodes.push(Node {
                        digest: parent.clone(),
                        ensemble_size: source.params.members.len(),
                        kind: NodeKind::Source(source.params.clone()),
                    });
                    index.insert(parent.clone(), i);
                    i
                }
                Some(AnyModelFile::Aggregate(aggregate)) => {
                    add_aggregate(closure, parent, aggregate, nodes, index)?
                }
                None => {
                    return Err(LineageError::MissingParents {
                        digests: vec![parent.clone()],
                    });
                }
            },
        };
        parents.push(i);
    }
    // What `TransAm::from_parts` checks, so both refuse the same files.
    let (d, k) = (file.aux.state_dim, parents.len());
    let invalid = |reason: String| {
        LineageError::Model(ModelError::InvalidConfig {
            field: "sources".into(),
            reason,
        })
    };
    match file.mode {
        AggregationMode::Scratch if k > 0 => {
            return Err(invalid(format!(
                "scratch mode takes no source models, got {k}"
            )));
        }
        mode if mode != AggregationMode::Scratch && k == 0 => {
            return Err(invalid(format!(
                "{mode:?} mode needs at least one source model"
            )));
        }
        _ => {}
    }
    ModelError::check_dim(
        "θ_agg length",
        file.weights.len(),
        format!("(K+1) × D = {} × {d}", k + 1),
        (k + 1) * d,
    )
    .map_err(LineageError::Model)?;
    ModelError::check_finite("θ_agg", &file.weights).map_err(LineageError::Model)?;
    let ensemble_size = if file.mode == AggregationMode::NoAux {
        parents
            .iter()
            .map(|&p| nodes[p].ensemble_size)
            .max()
            .unwrap_or(1)
    } else {
        file.aux.members.len()
    };
    let i = nodes.len();
    nodes.push(Node {
        digest: digest.to_string(),
        kind: NodeKind::Aggregate {
            mode: file.mode,
            weights: file.weights.clone(),
            aux: file.aux.clone(),
            parents,
        },
        ensemble_size,
    });
    index.insert(digest.to_string(), i);
    Ok(i)
}

/// Adds the evaluation of `node` on routing `table` to `plan` after those of its parents,
/// unless that (node, table) is planned already; returns its index. A parent's table is
/// its child's taken mod the parent's size, or the mean where `TransAm::predict` passes no
/// members (the child's batch has none, or the parent has one member).
fn plan(
    nodes: &[Node],
    node: usize,
    table: Option<Vec<u32>>,
    plan_so_far: &mut Vec<Evaluation>,
    planned: &mut HashMap<(usize, Option<Vec<u32>>), usize>,
) -> Result<usize, LineageError> {
    let key = (node, table);
    if let Some(&i) = planned.get(&key) {
        return Ok(i);
    }
    let (node, table) = key;
    let (parents, ensemble, is_source) = match &nodes[node].kind {
        NodeKind::Source(params) => (
            Vec::new(),
            Some(Ensemble::from_params(params.clone()).map_err(LineageError::Model)?),
            true,
        ),
        NodeKind::Aggregate {
            mode, aux, parents, ..
        } => {
            let mut evaluations = Vec::with_capacity(parents.len());
            for &parent in parents {
                let size = nodes[parent].ensemble_size as u32;
                let parent_table = match &table {
                    Some(t) if size > 1 => Some(t.iter().map(|&m| m % size).collect()),
                    _ => None,
                };
                evaluations.push(plan(nodes, parent, parent_table, plan_so_far, planned)?);
            }
            let ensemble = if *mode == AggregationMode::NoAux {
                None
            } else {
                Some(Ensemble::from_params(aux.clone()).map_err(LineageError::Model)?)
            };
            (evaluations, ensemble, false)
        }
    };
    let i = plan_so_far.len();
    plan_so_far.push(Evaluation {
        node,
        table: table.clone(),
        parents,
        ensemble,
        is_source,
        routing: Vec::new(),
        raw: Vec::new(),
        out: Vec::new(),
        runs: 0,
    });
    planned.insert((node, table), i);
    Ok(i)
}

impl Dynamics for ClosureModel {
    fn state_dim(&self) -> usize {
        self.state_dim
    }
    fn action_dim(&self) -> usize {
        self.action_dim
    }
    /// The aggregate's: its auxiliary ensemble's size, or without one its largest
    /// parent's.
    fn ensemble_size(&self) -> usize {
        self.mean_plan
            .last()
            .map_or(1, |root| self.nodes[root.node].ensemble_size)
    }
    /// Every model of the closure is an ensemble, whose rows are independent.
    fn rows_independent(&self) -> bool {
        true
    }
    fn predict(&mut self, batch: Batch<'_>, next: &mut [f32]) -> Result<(), ModelError> {
        let (d, a) = (self.state_dim, self.action_dim);
        let n = batch.rows(d, a, next)?;
        batch.check_members(self.ensemble_size())?;
        batch.check_finite()?;
        let len = n * d;
        let Self {
            nodes,
            member_plan,
            mean_plan,
            ..
        } = self;
        let plan = if batch.members.is_empty() {
            mean_plan
        } else {
            member_plan
        };
        // Every ensemble depends on the rows and its routing alone: all run at once.
        plan.par_iter_mut()
            .try_for_each(|evaluation| evaluation.evaluate(batch, len))?;
        let last = plan.len().saturating_sub(1);
        for i in 0..plan.len() {
            let (done, rest) = plan.split_at_mut(i);
            let Some(evaluation) = rest.first_mut() else {
                break;
            };
            let is_root = i == last;
            if let NodeKind::Aggregate { weights, mode, .. } = &nodes[evaluation.node].kind {
                let Evaluation {
                    parents, raw, out, ..
                } = &mut *evaluation;
                let dest = if is_root {
                    &mut *next
                } else {
                    ensure_len(out, len);
                    &mut out[..len]
                };
                let aux = (*mode != AggregationMode::NoAux).then(|| &raw[..len]);
                weighted_sum(
                    weights,
                    d,
                    parents.iter().map(|&p| done[p].output(len)),
                    aux,
                    batch.states,
                    dest,
                );
                evaluation.runs += 1;
            }
            // As `TransAm::predict` checks each source's prediction (the root's is the
            // caller's to check).
            if !is_root && let Some(index) = crate::error::first_non_finite(evaluation.output(len))
            {
                return Err(ModelError::NonFinite {
                    what: format!(
                        "prediction of {} in the closure",
                        nodes[evaluation.node].digest
                    ),
                    index,
                });
            }
        }
        Ok(())
    }
}

/// Reads the aggregate `bytes` with its closure ([`Closure::resolve`]) and builds its
/// target model ([`Closure::instantiate`]).
pub fn load_aggregate<F>(bytes: &[u8], fetch: F, max_depth: usize) -> Result<TransAm, LineageError>
where
    F: FnMut(&str) -> Option<Vec<u8>>,
{
    Closure::resolve(bytes, fetch, max_depth)?.instantiate()
}

/// `(parent digest, child digest, child metadata)` for each parent of `file`.
fn child_edges(digest: &str, file: &AggregateFile) -> Vec<(String, String, ModelMetadata)> {
    file.parents
        .iter()
        .map(|p| (p.clone(), digest.to_string(), file.metadata.clone()))
        .collect()
}

/// A parent fits its child: the same state and action dimensions, the same driver.
fn check_parent(
    child: &str,
    child_meta: &ModelMetadata,
    parent: &str,
    parent_meta: &ModelMetadata,
) -> Result<(), LineageError> {
    let fields = [
        (
            "state_dim",
            parent_meta.state_dim.to_string(),
            child_meta.state_dim.to_string(),
        ),
        (
            "action_dim",
            parent_meta.action_dim.to_string(),
            child_meta.action_dim.to_string(),
        ),
        (
            "driver",
            parent_meta.env.driver.clone(),
            child_meta.env.driver.clone(),
        ),
    ];
    for (field, parent_value, child_value) in fields {
        if parent_value != child_value {
            return Err(LineageError::ParentMismatch {
                child: child.to_string(),
                parent: parent.to_string(),
                field,
                parent_value,
                child_value,
            });
        }
    }
    Ok(())
}

fn too_deep(depth: usize, at_least: bool, max_depth: usize, digest: &str) -> LineageError {
    LineageError::TooDeep {
        depth,
        at_least,
        max_depth,
        digest: digest.to_string(),
    }
}
