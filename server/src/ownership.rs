//! Who may write what (docs/registry.md "Ownership"): the one check every write of the
//! domain modules (`models`, `yanks`, `runs`, `tokens`) goes through, and the only way to
//! write an audit record of a success.
//!
//! A write first [`claim`]s its object for an [`Actor`] against the object's owner: the
//! answer is a [`Permit`], or a refusal that is recorded in the audit log (on its own) and
//! becomes a 403 naming the owner and the principal. The audit record of a success can be
//! written only by [`Permit::record`], inside the write's transaction, so a write path
//! that skipped the check would have no way to put itself on the record, and the tests
//! that count records against writes would catch it.
//!
//! Owners: a model belongs to its `cell`, a run to its `target_cell`. A token without
//! `admin` can only upload for its own principal and create runs for it, so for such a
//! token that is the uploading or creating principal; an admin token acts for anyone, and
//! what it writes for a line belongs to that line. Tokens belong to no principal: only
//! admin tokens (and the command line) mint and revoke them.

use axum::http::StatusCode;

use crate::audit::{self, Entry, Outcome};
use crate::auth::Caller;
use crate::db::{Connection, Pool};
use crate::error::{ApiError, ApiResult};

/// Who is writing: a token (with the request it came with) or the command line.
#[derive(Debug, Clone)]
pub struct Actor {
    /// The token's id; `None` for the command line.
    pub token_id: Option<i64>,
    /// The token's label (what `uploaded_by`, `created_by` and `yanked_by` record).
    pub name: String,
    /// The line or cell it acts for.
    pub principal: String,
    /// Holds `admin`: acts for anyone.
    pub admin: bool,
    pub request_id: Option<String>,
}

/// The principal of the command line's writes (`transam-registry token …`), which act
/// with the operator's access to the database and so for anyone.
pub const CLI_PRINCIPAL: &str = "cli";

impl Actor {
    pub fn of(caller: &Caller, request_id: Option<String>) -> Actor {
        Actor {
            token_id: Some(caller.id),
            name: caller.name.clone(),
            principal: caller.principal.clone(),
            admin: caller.is_admin(),
            request_id,
        }
    }

    /// The command line.
    pub fn cli() -> Actor {
        Actor {
            token_id: None,
            name: CLI_PRINCIPAL.to_string(),
            principal: CLI_PRINCIPAL.to_string(),
            admin: true,
            request_id: None,
        }
    }
}

/// What a write does: the audit record's `action`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    ModelUpload,
    ModelPatch,
    ModelYank,
    ModelUnyank,
    AliasMove,
    RunCreate,
    RunEpisode,
    RunComplete,
    TokenCreate,
    TokenRevoke,
}

impl Action {
    pub const ALL: [Action; 10] = [
        Action::ModelUpload,
        Action::ModelPatch,
        Action::ModelYank,
        Action::ModelUnyank,
        Action::AliasMove,
        Action::RunCreate,
        Action::RunEpisode,
        Action::RunComplete,
        Action::TokenCreate,
        Action::TokenRevoke,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Action::ModelUpload => "model.upload",
            Action::ModelPatch => "model.patch",
            Action::ModelYank => "model.yank",
            Action::ModelUnyank => "model.unyank",
            Action::AliasMove => "alias.move",
            Action::RunCreate => "run.create",
            Action::RunEpisode => "run.episode",
            Action::RunComplete => "run.complete",
            Action::TokenCreate => "token.create",
            Action::TokenRevoke => "token.revoke",
        }
    }
}

/// What a write is about: the audit record's `object_kind` and `object`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Object {
    /// By digest.
    Model(String),
    Alias(String),
    Run(i64),
    Token(i64),
    /// A line or cell named by a write that creates something (an upload's `cell`, a
    /// run's `target_cell`): the object of its refusal, when there is no model or run yet.
    Cell(String),
}

impl Object {
    pub fn kind(&self) -> &'static str {
        match self {
            Object::Model(_) => "model",
            Object::Alias(_) => "alias",
            Object::Run(_) => "run",
            Object::Token(_) => "token",
            Object::Cell(_) => "cell",
        }
    }

    pub fn key(&self) -> String {
        match self {
            Object::Model(s) | Object::Alias(s) | Object::Cell(s) => s.clone(),
            Object::Run(id) | Object::Token(id) => id.to_string(),
        }
    }
}

/// Whom an object belongs to.
#[derive(Debug, Clone, Copy)]
pub enum Owner<'a> {
    /// A line or cell.
    Principal(&'a str),
    /// No principal: only admin tokens and the command line.
    AdminOnly,
}

/// Leave to write: the only way to append the audit record of a success.
#[must_use = "a write records itself with Permit::record in its transaction"]
#[derive(Debug)]
pub struct Permit<'a> {
    actor: &'a Actor,
    action: Action,
}

impl Permit<'_> {
    /// Appends the record of this write, inside its transaction.
    pub async fn record(
        self,
        conn: &mut Connection,
        object: &Object,
        detail: &str,
    ) -> Result<(), sqlx::Error> {
        audit::append(
            &mut *conn,
            &Entry::new(self.actor, self.action, object, Outcome::Ok, detail),
        )
        .await
    }
}

/// A write the owner rules refuse: [`Refused::record`] puts it on the record and gives the
/// 403.
#[derive(Debug)]
pub struct Refused<'a> {
    actor: &'a Actor,
    action: Action,
    object: Object,
    /// Boxed: a refusal travels in `Result`s, whose `Err` should stay small.
    error: Box<ApiError>,
}

impl Refused<'_> {
    /// Appends the refusal's record (a transaction of its own) and returns its 403; if the
    /// record cannot be written, the database's error instead (a refusal is never
    /// answered without its record).
    pub async fn record(self, pool: &Pool) -> ApiError {
        let detail = self.error.detail.clone();
        let entry = Entry::new(
            self.actor,
            self.action,
            &self.object,
            Outcome::Refused,
            &detail,
        );
        match audit::append(pool, &entry).await {
            Ok(()) => *self.error,
            Err(e) => e.into(),
        }
    }
}

/// Whether `actor` may do `action` on `object`, which `owner` owns: a [`Permit`] or the
/// refusal (not yet recorded). Pure, for writes that decide inside a transaction
/// (rolled back before the refusal is recorded).
pub fn decide<'a>(
    actor: &'a Actor,
    action: Action,
    object: Object,
    owner: Owner<'_>,
) -> Result<Permit<'a>, Refused<'a>> {
    let allowed = actor.admin || matches!(owner, Owner::Principal(p) if p == actor.principal);
    if allowed {
        return Ok(Permit { actor, action });
    }
    let p = &actor.principal;
    let (field, detail) = match (owner, &object) {
        (Owner::AdminOnly, o) => (
            "scope",
            format!(
                "{} {} can be changed only by an admin token; this token acts for {p}",
                o.kind(),
                o.key()
            ),
        ),
        (Owner::Principal(owner), Object::Cell(_)) if action == Action::ModelUpload => (
            "cell",
            format!(
                "the upload is for cell {owner}; this token acts for {p} (only an admin \
                 token uploads for another line)"
            ),
        ),
        (Owner::Principal(owner), Object::Cell(_)) => (
            "target_cell",
            format!(
                "target_cell is {owner}; this token acts for {p} (only an admin token \
                 reports for another cell)"
            ),
        ),
        (Owner::Principal(owner), o) => (
            match o {
                Object::Alias(_) => "aliases",
                Object::Run(_) => "id",
                _ => "ref",
            },
            format!(
                "{} {} belongs to {owner}; this token acts for {p}",
                o.kind(),
                o.key()
            ),
        ),
    };
    let error = Box::new(ApiError::new(StatusCode::FORBIDDEN, "not-owner", detail).field(field));
    Err(Refused {
        actor,
        action,
        object,
        error,
    })
}

/// [`decide`], with a refusal recorded and turned into its 403.
pub async fn claim<'a>(
    pool: &Pool,
    actor: &'a Actor,
    action: Action,
    object: Object,
    owner: Owner<'_>,
) -> ApiResult<Permit<'a>> {
    match decide(actor, action, object, owner) {
        Ok(permit) => Ok(permit),
        Err(refused) => Err(refused.record(pool).await),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn actor(principal: &str, admin: bool) -> Actor {
        Actor {
            token_id: Some(1),
            name: principal.into(),
            principal: principal.into(),
            admin,
            request_id: None,
        }
    }

    #[test]
    fn owners_and_admins_pass_others_are_told_whose_it_is() {
        let a = actor("line-a", false);
        let model = || Object::Model("ab".repeat(32));
        assert!(decide(&a, Action::ModelYank, model(), Owner::Principal("line-a")).is_ok());
        let e = decide(&a, Action::ModelYank, model(), Owner::Principal("line-b"))
            .err()
            .map(|r| *r.error);
        let e = e.unwrap_or_else(|| ApiError::internal("allowed"));
        assert_eq!(e.status, StatusCode::FORBIDDEN);
        assert!(
            e.detail.contains("belongs to line-b") && e.detail.contains("acts for line-a"),
            "{}",
            e.detail
        );
        let admin = actor("ops", true);
        assert!(
            decide(
                &admin,
                Action::ModelYank,
                model(),
                Owner::Principal("line-b")
            )
            .is_ok()
        );
        assert!(
            decide(
                &admin,
                Action::TokenRevoke,
                Object::Token(3),
                Owner::AdminOnly
            )
            .is_ok()
        );
        assert!(decide(&a, Action::TokenRevoke, Object::Token(3), Owner::AdminOnly).is_err());
        let upload = decide(
            &a,
            Action::ModelUpload,
            Object::Cell("line-b".into()),
            Owner::Principal("line-b"),
        );
        let e = upload.err().map(|r| *r.error);
        assert_eq!(e.and_then(|e| e.field).as_deref(), Some("cell"));
        let names: std::collections::BTreeSet<_> = Action::ALL.iter().map(|a| a.as_str()).collect();
        assert_eq!(names.len(), Action::ALL.len());
    }
}
