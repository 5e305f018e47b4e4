//! Users, their roles and API tokens; the author (`created_by`) of writes.
//!
//! A token is `rl_<public_id>_<secret>`: `public_id` is 12 random hex
//! digits (the lookup key, safe to print and to revoke by), `secret` 64
//! random hex digits (256 bits from the operating system's generator).
//! Only the SHA-256 of the whole token is stored: a fast hash is right for
//! a high-entropy secret (a slow password hash per request would be a
//! denial-of-service vector), and the stored hash is compared in constant
//! time. Tokens are shown once, when created.
//!
//! Functions take a connection (`&mut DbConn`) or any executor,
//! so a caller can compose them into its own transaction.

use std::fmt;
use std::str::FromStr;

use crate::DbConn;
use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};
use sqlx::{AnyExecutor, FromRow};
use subtle::ConstantTimeEq as _;

use crate::{Error, Result};

/// A user's role; each includes the ones before it (`Ord` follows that).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Read and export.
    Viewer,
    /// Drafts, edits, comments.
    Annotator,
    /// Review states, publishing drafts.
    Reviewer,
    /// Ingest, jobs, label runs, imports, schedules, users.
    Admin,
}

impl Role {
    pub const ALL: [Role; 4] = [Role::Viewer, Role::Annotator, Role::Reviewer, Role::Admin];

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Viewer => "viewer",
            Role::Annotator => "annotator",
            Role::Reviewer => "reviewer",
            Role::Admin => "admin",
        }
    }

    /// Whether this role may do what `needed` may.
    pub fn includes(self, needed: Role) -> bool {
        self >= needed
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Role {
    type Err = Error;
    fn from_str(s: &str) -> Result<Role> {
        Role::ALL
            .into_iter()
            .find(|r| r.as_str() == s)
            .ok_or_else(|| {
                Error::Core(radlab_core::Error::invalid(
                    "role",
                    format!("expected viewer, annotator, reviewer or admin, got {s:?}"),
                ))
            })
    }
}

/// A stored user.
#[derive(Debug, Clone, Serialize)]
pub struct User {
    pub user_id: i64,
    pub name: String,
    pub role: Role,
    pub created_us: i64,
}

/// A user with a count of its tokens still usable (`radlab user list`).
#[derive(Debug, Clone, Serialize)]
pub struct UserSummary {
    #[serde(flatten)]
    pub user: User,
    pub active_tokens: i64,
    pub last_used_us: Option<i64>,
}

#[derive(FromRow)]
struct UserRow {
    id: i64,
    name: String,
    role: String,
    created_us: i64,
}

impl TryFrom<UserRow> for User {
    type Error = Error;
    fn try_from(r: UserRow) -> Result<User> {
        Ok(User {
            user_id: r.id,
            role: r.role.parse().map_err(|_| Error::Corrupt {
                table: "users",
                column: "role",
                message: format!("unknown role {:?}", r.role),
            })?,
            name: r.name,
            created_us: r.created_us,
        })
    }
}

/// Check a user name: 1..=64 characters of `A-Z a-z 0-9 . _ -`.
pub fn validate_name(name: &str) -> Result<()> {
    let ok = (1..=64).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'));
    if ok {
        Ok(())
    } else {
        Err(Error::Core(radlab_core::Error::invalid(
            "name",
            format!("{name:?}: a user name is 1 to 64 characters of A-Z, a-z, 0-9, '.', '_', '-'"),
        )))
    }
}

/// Create a user; a name already taken is a conflict.
pub async fn add_user(conn: &mut DbConn, name: &str, role: Role, now_us: i64) -> Result<User> {
    validate_name(name)?;
    let row: std::result::Result<UserRow, sqlx::Error> = sqlx::query_as(
        "INSERT INTO users (name, role, created_us) VALUES ($1, $2, $3) RETURNING id, name, role, created_us",
    )
    .bind(name)
    .bind(role.as_str())
    .bind(now_us)
    .fetch_one(&mut *conn)
    .await;
    match row {
        Ok(r) => r.try_into(),
        Err(sqlx::Error::Database(d)) if d.is_unique_violation() => Err(Error::Conflict(format!(
            "a user named {name:?} exists already"
        ))),
        Err(e) => Err(e.into()),
    }
}

pub async fn find_user(exec: impl AnyExecutor<'_>, name: &str) -> Result<User> {
    let row: Option<UserRow> =
        sqlx::query_as("SELECT id, name, role, created_us FROM users WHERE name = $1")
            .bind(name)
            .fetch_optional(exec)
            .await?;
    row.ok_or_else(|| Error::NotFound {
        what: "user",
        id: name.to_string(),
    })?
    .try_into()
}

pub async fn count_users(exec: impl AnyExecutor<'_>) -> Result<i64> {
    Ok(sqlx::query_scalar("SELECT COUNT(*) FROM users")
        .fetch_one(exec)
        .await?)
}

/// Every user, by id, with its usable tokens counted at `now_us`.
pub async fn list_users(exec: impl AnyExecutor<'_>, now_us: i64) -> Result<Vec<UserSummary>> {
    let rows: Vec<(i64, String, String, i64, i64, Option<i64>)> = sqlx::query_as(
        "SELECT u.id, u.name, u.role, u.created_us, \
         (SELECT COUNT(*) FROM api_tokens t WHERE t.user_id = u.id AND t.revoked_us IS NULL \
            AND (t.expires_us IS NULL OR t.expires_us > $1)), \
         (SELECT MAX(last_used_us) FROM api_tokens t WHERE t.user_id = u.id) \
         FROM users u ORDER BY u.id",
    )
    .bind(now_us)
    .fetch_all(exec)
    .await?;
    rows.into_iter()
        .map(
            |(id, name, role, created_us, active_tokens, last_used_us)| {
                Ok(UserSummary {
                    user: UserRow {
                        id,
                        name,
                        role,
                        created_us,
                    }
                    .try_into()?,
                    active_tokens,
                    last_used_us,
                })
            },
        )
        .collect()
}

/// Length of the public id, hex digits.
pub const PUBLIC_ID_HEX: usize = 12;
/// Length of the secret, hex digits (256 bits).
pub const SECRET_HEX: usize = 64;

fn random_hex(bytes: usize) -> Result<String> {
    let mut buf = vec![0u8; bytes];
    getrandom::fill(&mut buf).map_err(|e| Error::Io {
        path: "<operating system random source>".into(),
        source: std::io::Error::other(e.to_string()),
    })?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// SHA-256 of a whole token string.
pub fn hash_token(token: &str) -> [u8; 32] {
    Sha256::digest(token.as_bytes()).into()
}

/// The public id of a well-formed token (`rl_<12 hex>_<64 hex>`), else None.
pub fn parse_token(token: &str) -> Option<&str> {
    let rest = token.strip_prefix("rl_")?;
    let (public_id, secret) = rest.split_once('_')?;
    let hex = |s: &str, n: usize| s.len() == n && s.bytes().all(|b| b.is_ascii_hexdigit());
    (hex(public_id, PUBLIC_ID_HEX) && hex(secret, SECRET_HEX)).then_some(public_id)
}

/// A freshly issued token: `token` is shown once and never stored.
#[derive(Debug, Clone, Serialize)]
pub struct IssuedToken {
    pub token_id: String,
    pub token: String,
    pub user_id: i64,
    pub read_only: bool,
    pub expires_us: Option<i64>,
}

/// Issue a token for `user_id`.
pub async fn create_token(
    conn: &mut DbConn,
    user_id: i64,
    read_only: bool,
    expires_us: Option<i64>,
    now_us: i64,
) -> Result<IssuedToken> {
    let public_id = random_hex(PUBLIC_ID_HEX / 2)?;
    let token = format!("rl_{public_id}_{}", random_hex(SECRET_HEX / 2)?);
    sqlx::query(
        "INSERT INTO api_tokens (public_id, user_id, sha256, read_only, created_us, expires_us) \
         VALUES ($1, $2, $3, $4, $5, $6)",
    )
    .bind(&public_id)
    .bind(user_id)
    .bind(hash_token(&token).as_slice())
    .bind(read_only as i64)
    .bind(now_us)
    .bind(expires_us)
    .execute(&mut *conn)
    .await?;
    Ok(IssuedToken {
        token_id: public_id,
        token,
        user_id,
        read_only,
        expires_us,
    })
}

/// Revoke the token with public id `token_id` (revoking twice is a no-op
/// that keeps the first instant).
pub async fn revoke_token(exec: impl AnyExecutor<'_>, token_id: &str, now_us: i64) -> Result<()> {
    let r = sqlx::query(
        "UPDATE api_tokens SET revoked_us = COALESCE(revoked_us, $1) WHERE public_id = $2",
    )
    .bind(now_us)
    .bind(token_id)
    .execute(exec)
    .await?;
    if r.rows_affected() == 0 {
        return Err(Error::NotFound {
            what: "token",
            id: token_id.to_string(),
        });
    }
    Ok(())
}

/// Who a valid token speaks for.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Authenticated {
    /// Row id of the token (for [`touch_token`]).
    #[serde(skip)]
    pub token_row: i64,
    pub token_id: String,
    pub user_id: i64,
    pub name: String,
    /// The user's role.
    pub role: Role,
    pub read_only: bool,
    #[serde(skip)]
    pub last_used_us: Option<i64>,
}

impl Authenticated {
    /// The role requests act with: a read-only token acts as a viewer.
    pub fn effective_role(&self) -> Role {
        if self.read_only {
            Role::Viewer
        } else {
            self.role
        }
    }
}

/// Why a token was refused (never shown to the client in more detail than
/// "unauthenticated"; kept for the server's own accounting and tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    Malformed,
    Unknown,
    WrongSecret,
    Revoked,
    Expired,
}

impl Refused {
    pub fn as_str(self) -> &'static str {
        match self {
            Refused::Malformed => "malformed token",
            Refused::Unknown => "unknown token",
            Refused::WrongSecret => "wrong token",
            Refused::Revoked => "revoked token",
            Refused::Expired => "expired token",
        }
    }
}

#[derive(FromRow)]
struct TokenRow {
    id: i64,
    sha256: Vec<u8>,
    read_only: i64,
    expires_us: Option<i64>,
    revoked_us: Option<i64>,
    last_used_us: Option<i64>,
    user_id: i64,
    name: String,
    role: String,
}

/// Check `token` at `now_us`: one indexed lookup by the public id, then a
/// constant-time comparison of the SHA-256 of the whole token.
pub async fn authenticate(
    exec: impl AnyExecutor<'_>,
    token: &str,
    now_us: i64,
) -> Result<std::result::Result<Authenticated, Refused>> {
    let Some(public_id) = parse_token(token) else {
        return Ok(Err(Refused::Malformed));
    };
    let row: Option<TokenRow> = sqlx::query_as(
        "SELECT t.id, t.sha256, t.read_only, t.expires_us, t.revoked_us, t.last_used_us, \
         u.id AS user_id, u.name, u.role \
         FROM api_tokens t JOIN users u ON u.id = t.user_id WHERE t.public_id = $1",
    )
    .bind(public_id)
    .fetch_optional(exec)
    .await?;
    Ok(check_row(row, token, public_id, now_us))
}

fn check_row(
    row: Option<TokenRow>,
    token: &str,
    public_id: &str,
    now_us: i64,
) -> std::result::Result<Authenticated, Refused> {
    let Some(row) = row else {
        // Hash anyway so an unknown id costs what a known one does.
        let _ = hash_token(token);
        return Err(Refused::Unknown);
    };
    let presented = hash_token(token);
    if !bool::from(presented.as_slice().ct_eq(row.sha256.as_slice())) {
        return Err(Refused::WrongSecret);
    }
    if row.revoked_us.is_some() {
        return Err(Refused::Revoked);
    }
    if row.expires_us.is_some_and(|e| e <= now_us) {
        return Err(Refused::Expired);
    }
    let role = row.role.parse().map_err(|_| Refused::Unknown)?;
    Ok(Authenticated {
        token_row: row.id,
        token_id: public_id.to_string(),
        user_id: row.user_id,
        name: row.name,
        role,
        read_only: row.read_only != 0,
        last_used_us: row.last_used_us,
    })
}

/// How often `last_used_us` is refreshed at most, µs.
pub const TOUCH_INTERVAL_US: i64 = 60_000_000;

/// Whether a token last used at `last_used_us` should be touched at `now_us`.
pub fn needs_touch(last_used_us: Option<i64>, now_us: i64) -> bool {
    last_used_us.is_none_or(|t| now_us - t >= TOUCH_INTERVAL_US)
}

/// Record a use of a token (callers do it at most once a minute, see
/// [`needs_touch`]; the WHERE clause keeps racing callers to one write).
pub async fn touch_token(exec: impl AnyExecutor<'_>, token_row: i64, now_us: i64) -> Result<()> {
    sqlx::query(
        "UPDATE api_tokens SET last_used_us = $1 WHERE id = $2 \
         AND (last_used_us IS NULL OR last_used_us <= $3)",
    )
    .bind(now_us)
    .bind(token_row)
    .bind(now_us - TOUCH_INTERVAL_US)
    .execute(exec)
    .await?;
    Ok(())
}

/// A row whose author to record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Authored {
    LabelVersion(i64),
    Job(i64),
    /// A label run; the trigger hands the author down to the run's jobs
    /// (and the jobs to the versions they make).
    LabelRun(i64),
    Schedule(i64),
    DetectionSet(i64),
}

/// Record `user_id` as the author of `what` (only where none is recorded:
/// an idempotent repeat by someone else does not take authorship).
pub async fn set_author(exec: impl AnyExecutor<'_>, what: Authored, user_id: i64) -> Result<()> {
    let (sql, id) = match what {
        Authored::LabelVersion(id) => (
            "UPDATE label_versions SET created_by = $1 WHERE id = $2 AND created_by IS NULL",
            id,
        ),
        Authored::Job(id) => (
            "UPDATE jobs SET created_by = $1 WHERE id = $2 AND created_by IS NULL",
            id,
        ),
        Authored::LabelRun(id) => (
            "UPDATE label_runs SET created_by = $1 WHERE id = $2 AND created_by IS NULL",
            id,
        ),
        Authored::Schedule(id) => (
            "UPDATE schedules SET created_by = $1 WHERE id = $2 AND created_by IS NULL",
            id,
        ),
        Authored::DetectionSet(id) => (
            "UPDATE detection_sets SET created_by = $1 WHERE id = $2 AND created_by IS NULL",
            id,
        ),
    };
    sqlx::query(sql)
        .bind(user_id)
        .bind(id)
        .execute(exec)
        .await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roles_include_the_ones_before() {
        assert!(Role::Admin.includes(Role::Viewer));
        assert!(Role::Reviewer.includes(Role::Annotator));
        assert!(!Role::Annotator.includes(Role::Reviewer));
        assert!(!Role::Viewer.includes(Role::Annotator));
        for r in Role::ALL {
            assert_eq!(r.as_str().parse::<Role>().unwrap(), r);
        }
        assert!("root".parse::<Role>().is_err());
    }

    #[test]
    fn token_format_parses_and_refuses() {
        let t = format!("rl_{}_{}", "0123456789ab", "f".repeat(64));
        assert_eq!(parse_token(&t), Some("0123456789ab"));
        assert_eq!(parse_token(&t[..t.len() - 1]), None);
        assert_eq!(parse_token(&t.replace("rl_", "rk_")), None);
        assert_eq!(parse_token(&t.replace("ab_", "ag_")), None);
        assert_eq!(parse_token(""), None);
    }

    #[test]
    fn sha256_matches_a_known_vector() {
        // FIPS 180-2, appendix B.1: SHA-256("abc").
        let h = hash_token("abc");
        let hex: String = h.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(
            hex,
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn touch_at_most_once_a_minute() {
        assert!(needs_touch(None, 0));
        assert!(!needs_touch(Some(1_000), 1_000 + TOUCH_INTERVAL_US - 1));
        assert!(needs_touch(Some(1_000), 1_000 + TOUCH_INTERVAL_US));
    }

    #[tokio::test]
    async fn issue_check_revoke_expire() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        let store = crate::Store::open(&url, dir.path()).await.unwrap();
        let mut c = store.pool.acquire().await.unwrap();
        let u = add_user(&mut c, "ana", Role::Reviewer, 10).await.unwrap();
        assert!(matches!(
            add_user(&mut c, "ana", Role::Admin, 11).await,
            Err(Error::Conflict(_))
        ));
        assert!(add_user(&mut c, "a b", Role::Admin, 11).await.is_err());
        let t = create_token(&mut c, u.user_id, false, None, 20)
            .await
            .unwrap();
        let ok = authenticate(&mut *c, &t.token, 30).await.unwrap().unwrap();
        assert_eq!((ok.name.as_str(), ok.role), ("ana", Role::Reviewer));
        assert_eq!(ok.effective_role(), Role::Reviewer);
        // One flipped secret digit: refused.
        let mut bad = t.token.clone().into_bytes();
        let last = bad.len() - 1;
        bad[last] = if bad[last] == b'0' { b'1' } else { b'0' };
        let bad = String::from_utf8(bad).unwrap();
        assert_eq!(
            authenticate(&mut *c, &bad, 30).await.unwrap(),
            Err(Refused::WrongSecret)
        );
        let ro = create_token(&mut c, u.user_id, true, Some(100), 20)
            .await
            .unwrap();
        let a = authenticate(&mut *c, &ro.token, 99).await.unwrap().unwrap();
        assert_eq!(a.effective_role(), Role::Viewer);
        assert_eq!(
            authenticate(&mut *c, &ro.token, 100).await.unwrap(),
            Err(Refused::Expired)
        );
        revoke_token(&mut *c, &t.token_id, 40).await.unwrap();
        assert_eq!(
            authenticate(&mut *c, &t.token, 41).await.unwrap(),
            Err(Refused::Revoked)
        );
        assert!(matches!(
            revoke_token(&mut *c, "000000000000", 40).await,
            Err(Error::NotFound { .. })
        ));
        touch_token(&mut *c, a.token_row, 50).await.unwrap();
        let users = list_users(&mut *c, 60).await.unwrap();
        assert_eq!(users[0].active_tokens, 1);
        assert_eq!(users[0].last_used_us, Some(50));
    }

    #[tokio::test]
    async fn authorship_flows_from_schedule_to_run_to_jobs_to_versions() {
        let dir = tempfile::tempdir().unwrap();
        let url = format!("sqlite://{}", dir.path().join("t.db").display());
        let store = crate::Store::open(&url, dir.path()).await.unwrap();
        let mut c = store.pool.acquire().await.unwrap();
        let u = add_user(&mut c, "ana", Role::Admin, 10).await.unwrap();
        let q = |sql: &'static str| sqlx::query(sql);
        q("INSERT INTO sequences (id, name, root_path, copied, calibration_json, created_us) VALUES (1, 's', '/s', 0, '{}', 0)")
            .execute(&mut *c).await.unwrap();
        q("INSERT INTO schedules (id, cron, sequences_json, stages_json, cursor_us, created_us) VALUES (1, '* * * * *', '[1]', '[]', 0, 0)")
            .execute(&mut *c).await.unwrap();
        set_author(&mut *c, Authored::Schedule(1), u.user_id)
            .await
            .unwrap();
        // A fire of the schedule: a run, its job, the job's version.
        q("INSERT INTO label_runs (id, sequence_id, stages_json, schedule_id, created_us) VALUES (1, 1, '[]', 1, 0)")
            .execute(&mut *c).await.unwrap();
        q("INSERT INTO jobs (id, kind, status, run_after_us, run_id, created_us) VALUES (1, 'fuse', 'queued', 0, 1, 0)")
            .execute(&mut *c).await.unwrap();
        q("INSERT INTO label_versions (id, sequence_id, kind, frame, job_id, code_version, creator, created_us) VALUES (1, 1, 'radar', 'radar', 1, 'x', 'job 1', 0)")
            .execute(&mut *c).await.unwrap();
        // A run made by a request: its author is recorded after its jobs.
        q("INSERT INTO label_runs (id, sequence_id, stages_json, created_us) VALUES (2, 1, '[]', 0)")
            .execute(&mut *c).await.unwrap();
        q("INSERT INTO jobs (id, kind, status, run_after_us, run_id, created_us) VALUES (2, 'fuse', 'queued', 0, 2, 0)")
            .execute(&mut *c).await.unwrap();
        set_author(&mut *c, Authored::LabelRun(2), u.user_id)
            .await
            .unwrap();
        for sql in [
            "SELECT created_by FROM label_runs WHERE id = 1",
            "SELECT created_by FROM jobs WHERE id = 1",
            "SELECT created_by FROM label_versions WHERE id = 1",
            "SELECT created_by FROM jobs WHERE id = 2",
        ] {
            let by: Option<i64> = sqlx::query_scalar(sql).fetch_one(&mut *c).await.unwrap();
            assert_eq!(by, Some(u.user_id), "{sql}");
        }
        // Authorship is not taken over by a later writer.
        let other = add_user(&mut c, "bo", Role::Admin, 10).await.unwrap();
        set_author(&mut *c, Authored::Job(1), other.user_id)
            .await
            .unwrap();
        let by: Option<i64> = sqlx::query_scalar("SELECT created_by FROM jobs WHERE id = 1")
            .fetch_one(&mut *c)
            .await
            .unwrap();
        assert_eq!(by, Some(u.user_id));
    }
}
