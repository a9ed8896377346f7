//! Which failed calls are tried again, and when: the one retry policy of every call.
//!
//! Decided by the gRPC status code alone, never by the message's words:
//!
//! - no answer at all (the connection failed: UNAVAILABLE or a transport error without
//!   a status from the server) -> `Reconnect`, for as long as `give_up_after` allows;
//! - UNAVAILABLE from the server itself (it is up but not ready, e.g. preparing the
//!   library, or busy: a full queue) -> `Wait`, as long;
//! - anything else is shown at once. RESOURCE_EXHAUSTED in particular says "ask for
//!   less" (too large, at your quota), which no retry cures (docs/service.md).

use std::time::Duration;

use tonic::{Code, Status};

/// Why a call is tried again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The server did not answer: reconnect.
    Reconnect,
    /// The server answered "not ready yet" or "busy, retry".
    Wait,
}

/// True when the server itself sent `s` (tonic attaches the transport's error as the
/// source of a status it made up locally).
pub fn reached(s: &Status) -> bool {
    std::error::Error::source(s).is_none()
}

/// Whether `s` is worth another try, and why; None: show the error.
pub fn kind(s: &Status) -> Option<Kind> {
    match s.code() {
        Code::Unavailable if reached(s) => Some(Kind::Wait),
        Code::Unavailable => Some(Kind::Reconnect),
        Code::Unknown if !reached(s) || s.message().contains("transport") => Some(Kind::Reconnect),
        _ => None,
    }
}

/// What one call has tried so far.
#[derive(Debug, Clone)]
pub struct Tries {
    /// The wait before the next try of a call the server did not answer or was not
    /// ready for: doubles each time, up to 2 s.
    backoff: Duration,
}

impl Default for Tries {
    fn default() -> Self {
        Self {
            backoff: Duration::from_millis(100),
        }
    }
}

impl Tries {
    /// The wait before trying again (`give_up_after` decides when to stop).
    pub fn next_wait(&mut self) -> Duration {
        let wait = self.backoff;
        self.backoff = (self.backoff * 2).min(Duration::from_secs(2));
        wait
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unreached(code: Code) -> Status {
        let mut s = Status::new(code, "transport error");
        s.set_source(std::sync::Arc::new(std::io::Error::other("refused")));
        s
    }

    #[test]
    fn the_code_decides_not_the_words() {
        let busy = Status::unavailable("busy, retry");
        assert_eq!(kind(&busy), Some(Kind::Wait));
        let not_busy = Status::invalid_argument("the server is busy; retry");
        assert_eq!(kind(&not_busy), None);
        assert_eq!(kind(&Status::unavailable("preparing")), Some(Kind::Wait));
        assert_eq!(kind(&unreached(Code::Unavailable)), Some(Kind::Reconnect));
        assert_eq!(kind(&unreached(Code::Unknown)), Some(Kind::Reconnect));
        for code in [
            Code::NotFound,
            Code::PermissionDenied,
            Code::FailedPrecondition,
            Code::Internal,
            Code::ResourceExhausted,
        ] {
            assert_eq!(kind(&Status::new(code, "x")), None, "{code:?}");
        }
    }

    #[test]
    fn reconnect_backoff_doubles_up_to_two_seconds() {
        let mut t = Tries::default();
        let waits: Vec<Duration> = (0..8).map(|_| t.next_wait()).collect();
        assert_eq!(waits[0], Duration::from_millis(100));
        assert_eq!(waits[1], Duration::from_millis(200));
        assert_eq!(*waits.last().unwrap(), Duration::from_secs(2));
    }
}
