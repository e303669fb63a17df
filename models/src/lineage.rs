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
//! **Shared ancestors.** A model reached by two paths is fetched, verified and parsed once;
//! [`Closure::instantiate`] builds one instance per path (the `Dynamics` instances own
//! their scratch buffers), so a shared ancestor is evaluated once per path.

use std::collections::{BTreeMap, BTreeSet};

use sha2::{Digest, Sha256};
use thiserror::Error;

use crate::ensemble::Ensemble;
use crate::format::{
    AggregateFile, AnyModelFile, FormatError, ModelMetadata, read_aggregate, read_any,
};
use crate::transam::TransAm;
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
