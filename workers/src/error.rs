//! The one error type of radlab-workers.

/// What can go wrong running a stage.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(transparent)]
    Store(#[from] radlab_store::Error),
    #[error(transparent)]
    Core(#[from] radlab_core::Error),
    /// The input directory or a file in it is unusable.
    #[error("{path}: {message}")]
    Input { path: String, message: String },
    /// The requested path is not below any allowed ingest root.
    #[error(
        "path {path} is outside the allowed ingest roots ({roots}); set RADLAB_INGEST_ROOTS to allow it"
    )]
    PathNotAllowed { path: String, roots: String },
    /// Bad job parameters: names the field (`kind`, `params`,
    /// `params.version`, `stages[1]`, ...).
    #[error("invalid {field}: {message}")]
    Params { field: String, message: String },
    #[error("job was cancelled")]
    Cancelled,
    /// The worker is shutting down: the job goes back to the queue.
    #[error("job released: the worker is shutting down")]
    Released,
    /// Another worker holds the job now; this attempt's output is dropped.
    #[error("lease lost: another worker holds the job")]
    LeaseLost,
    #[error("internal error: {0}")]
    Internal(String),
}

/// Result alias of radlab-workers.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A bad parameter, named.
    pub fn params(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Params {
            field: field.into(),
            message: message.into(),
        }
    }
    pub fn input(path: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            message: message.into(),
        }
    }
}
