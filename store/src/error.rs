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

impl Error {
    pub(crate) fn io(path: impl Into<String>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }
}
