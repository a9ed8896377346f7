//! Which failed calls are tried again, and when: the one retry policy of every call.
//!
//! Decided by the gRPC status code alone, never by the message's words:
//!
//! - no answer at all (the connection failed: UNAVAILABLE or a transport error without
//!   a status from the server) -> `Reconnect`, for as long as `give_up_after` allows;
//! - UNAVAILABLE from the server itself (it is up but not ready, e.g. preparing the
//!   library) -> `Wait`, as long;
//! - RESOURCE_EXHAUSTED from the server -> `Busy`: its queue for that kind of work is
//!   full; tried again a few times with a short backoff, then the error is shown, since
//!   the same code also says "too large" or "at your quota", which no retry cures.
//!
//! gRPC's status guide names UNAVAILABLE as the code to retry; this server answers a
//! full queue with RESOURCE_EXHAUSTED, so both are retried here.

use std::time::Duration;

use tonic::{Code, Status};

/// How many times a busy answer is tried again before its error is shown.
pub const BUSY_RETRIES: u32 = 5;

/// Why a call is tried again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// The server did not answer: reconnect.
    Reconnect,
    /// The server answered "not ready yet".
    Wait,
    /// The server answered "busy with other requests".
    Busy,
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
        Code::ResourceExhausted if reached(s) => Some(Kind::Busy),
        _ => None,
    }
}

/// What one call has tried so far.
#[derive(Debug, Clone)]
pub struct Tries {
    /// The wait before the next try of a call the server did not answer or was not
    /// ready for: doubles each time, up to 2 s.
    backoff: Duration,
    /// Busy answers so far.
    pub busy: u32,
}

impl Default for Tries {
    fn default() -> Self {
        Self {
            backoff: Duration::from_millis(100),
            busy: 0,
        }
    }
}

impl Tries {
    /// The wait before trying again after a failure of `kind`; None: give up now.
    pub fn next(&mut self, kind: Kind) -> Option<Duration> {
        match kind {
            Kind::Busy => {
                if self.busy >= BUSY_RETRIES {
                    return None;
                }
                self.busy += 1;
                // 0.25, 0.5, 1, 2, 2 s: about 6 s in all, long enough for an upload
                // ahead in the queue, short enough that a real limit shows soon.
                Some(
                    Duration::from_millis(250 << (self.busy - 1).min(3))
                        .min(Duration::from_secs(2)),
                )
            }
            Kind::Reconnect | Kind::Wait => {
                let wait = self.backoff;
                self.backoff = (self.backoff * 2).min(Duration::from_secs(2));
                Some(wait)
            }
        }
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
        let busy = Status::resource_exhausted("anything at all");
        assert_eq!(kind(&busy), Some(Kind::Busy));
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
        ] {
            assert_eq!(kind(&Status::new(code, "x")), None, "{code:?}");
        }
    }

    #[test]
    fn busy_is_tried_a_few_times_with_a_short_backoff_then_shown() {
        let mut t = Tries::default();
        let waits: Vec<Duration> = std::iter::from_fn(|| t.next(Kind::Busy)).collect();
        assert_eq!(waits.len(), BUSY_RETRIES as usize);
        assert!(waits.windows(2).all(|w| w[0] <= w[1]), "{waits:?}");
        let total: Duration = waits.iter().sum();
        assert!(
            total >= Duration::from_secs(3) && total <= Duration::from_secs(10),
            "{total:?}"
        );
        assert_eq!(
            t.next(Kind::Busy),
            None,
            "a sixth busy answer must be shown"
        );
        // Not being reachable is another matter: tried on, whatever the busy count.
        assert!(t.next(Kind::Reconnect).is_some());
    }

    #[test]
    fn reconnect_backoff_doubles_up_to_two_seconds() {
        let mut t = Tries::default();
        let waits: Vec<Duration> = (0..8).filter_map(|_| t.next(Kind::Wait)).collect();
        assert_eq!(waits[0], Duration::from_millis(100));
        assert_eq!(waits[1], Duration::from_millis(200));
        assert_eq!(*waits.last().unwrap(), Duration::from_secs(2));
    }
}
