//! Why the daemon refused a client's request, typed so the HTTP side can pick the
//! status code without parsing messages. Library failures inside a session are not
//! refusals: they end the session with an error line (see `record::error_line`).

use crate::Error;

/// A refused request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// The request is malformed or names something invalid (400).
    BadRequest(String),
    /// No such session or file (404).
    NotFound(String),
    /// The request contradicts the session's state, or the name is taken (409).
    Conflict(String),
    /// The queue is full or the daemon is shutting down (503).
    Unavailable(String),
    /// The daemon failed to carry out a valid request (500).
    Internal(String),
}

impl Refusal {
    pub fn message(&self) -> &str {
        match self {
            Self::BadRequest(m) | Self::NotFound(m) | Self::Conflict(m) | Self::Unavailable(m) | Self::Internal(m) => m,
        }
    }
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.message())
    }
}

impl std::error::Error for Refusal {}

impl From<Error> for Refusal {
    fn from(e: Error) -> Self {
        match e {
            Error::Invalid(m) => Self::BadRequest(m),
            other => Self::Internal(crate::daemon::record::error_line("request", &other)),
        }
    }
}
