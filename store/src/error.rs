//! The one error type of radlab-store.

/// What can go wrong reading or writing radlab's database and blobs.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("database error: {0}")]
    Db(#[from] sqlx::Error),
    #[error("database migration failed: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("blob store error: {0}")]
    Blob(#[from] object_store::Error),
    #[error("{what} {id} not found")]
    NotFound { what: &'static str, id: String },
    #[error("conflict: {0}")]
    Conflict(String),
    /// A setting (database URL, blob store URL) that cannot be used.
    #[error("configuration: {0}")]
    Config(String),
    /// A stored file no longer matches what was ingested.
    #[error("file {path} changed since ingest ({detail}); re-ingest the sequence")]
    FileChanged { path: String, detail: String },
    /// A stored file is gone (deleted in place, or its blob removed).
    #[error("file {path} is missing ({detail}); restore it or re-ingest the sequence")]
    FileMissing { path: String, detail: String },
    #[error("I/O error on {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("corrupt stored value in {table}.{column}: {message}")]
    Corrupt {
        table: &'static str,
        column: &'static str,
        message: String,
    },
    #[error(transparent)]
    Core(#[from] radlab_core::Error),
}

/// Result alias of radlab-store.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Why the database or the disk cannot take a write now (a fault, not a bad
/// request: the same request can succeed later).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unavailable {
    /// Another writer holds the lock past the busy timeout (SQLite
    /// `SQLITE_BUSY` / `SQLITE_LOCKED`, Postgres `55P03` / `40P01`), or no
    /// pool connection came free in time.
    Busy,
    /// The database takes no writes (SQLite `SQLITE_READONLY`, Postgres
    /// `25006`: a read-only transaction or a standby).
    ReadOnly,
    /// The disk is full (SQLite `SQLITE_FULL`, Postgres `53100`, `ENOSPC`
    /// writing a blob).
    Full,
}

/// [`Unavailable`] of a database error, by SQLite result code (primary code
/// = the low byte of the extended code) or Postgres SQLSTATE.
fn unavailable_of_db(e: &sqlx::Error) -> Option<Unavailable> {
    match e {
        sqlx::Error::PoolTimedOut => return Some(Unavailable::Busy),
        sqlx::Error::Database(d) => {
            let code = d.code()?;
            // A SQLSTATE can be all digits (25006), so the backend decides
            // how the code reads, not its spelling.
            if d.try_downcast_ref::<sqlx::postgres::PgDatabaseError>()
                .is_some()
            {
                return match code.as_ref() {
                    "55P03" | "40P01" | "40001" => Some(Unavailable::Busy),
                    "25006" => Some(Unavailable::ReadOnly),
                    "53100" => Some(Unavailable::Full),
                    _ => None,
                };
            }
            if let Ok(n) = code.parse::<i64>() {
                return match n & 0xff {
                    5 | 6 => Some(Unavailable::Busy),
                    8 => Some(Unavailable::ReadOnly),
                    13 => Some(Unavailable::Full),
                    _ => None,
                };
            }
        }
        _ => {}
    }
    None
}

impl Unavailable {
    /// The error code the API answers with (docs/design/interfaces.md, "Errors")
    /// and the CLI prints.
    pub fn code(self) -> &'static str {
        match self {
            Unavailable::Busy => "database_busy",
            Unavailable::ReadOnly => "database_read_only",
            Unavailable::Full => "storage_full",
        }
    }

    /// What the caller is told: the fault, and that nothing was written.
    pub fn message(self) -> &'static str {
        match self {
            Unavailable::Busy => {
                "the database is locked by another writer past the busy timeout; nothing was written; retry"
            }
            Unavailable::ReadOnly => {
                "the database takes no writes now (read-only); nothing was written"
            }
            Unavailable::Full => "the server's storage is full; nothing was written",
        }
    }
}

/// Whether `e` or one of its sources is an I/O error of a full disk
/// (`ENOSPC`, `EDQUOT`): object_store wraps the I/O error of a blob write
/// one or two levels deep.
fn storage_full_in_chain(e: &(dyn std::error::Error + 'static)) -> bool {
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(err) = cur {
        if let Some(io) = err.downcast_ref::<std::io::Error>()
            && matches!(
                io.kind(),
                std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded
            )
        {
            return true;
        }
        cur = err.source();
    }
    false
}

impl Error {
    /// Whether this error means the database or disk cannot take the write
    /// now (answered as 503 with `Retry-After`, not as an internal error).
    pub fn unavailable(&self) -> Option<Unavailable> {
        match self {
            Error::Db(e) => unavailable_of_db(e),
            Error::Io { source, .. } if storage_full_in_chain(source) => Some(Unavailable::Full),
            Error::Blob(e) if storage_full_in_chain(e) => Some(Unavailable::Full),
            _ => None,
        }
    }

    pub(crate) fn io(path: impl Into<String>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
