//! The one error type of radlab-core.

/// Everything that can go wrong in core. Each variant says *where* (file,
/// line or row, field) and *what*, so the message alone lets a user fix
/// their input.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file or byte buffer does not follow its format.
    /// `source` names the file (or "<request>"), `at` the line/row/column.
    #[error("{source_name}{}: {message}", at.as_ref().map(|a| format!(" ({a})")).unwrap_or_default())]
    Format {
        source_name: String,
        at: Option<String>,
        message: String,
    },
    /// A value is well-formed but not acceptable (NaN, negative size,
    /// non-rigid transform, time outside a pose span, ...).
    #[error("invalid {field}: {message}")]
    Invalid { field: String, message: String },
}

impl Error {
    /// A format error in `source_name` at `at` (for example "line 3").
    pub fn format(
        source_name: impl Into<String>,
        at: Option<String>,
        message: impl Into<String>,
    ) -> Self {
        Error::Format {
            source_name: source_name.into(),
            at,
            message: message.into(),
        }
    }

    /// An invalid value of `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Error::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// Result alias of radlab-core.
pub type Result<T, E = Error> = std::result::Result<T, E>;
