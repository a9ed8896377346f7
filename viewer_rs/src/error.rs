//! The viewer's one error type. A failure stays typed (what was being done, the gRPC
//! code, the server's message, where in a file) from the network thread to the screen,
//! and becomes plain words only when it is shown, so tests and the UI can ask what it
//! was (`code`, `location`) rather than parse a sentence.

use std::fmt;

use tonic::{Code, Status};

#[derive(Debug, Clone, PartialEq)]
pub enum Problem {
    /// A call ended with this status; `reached`: the server itself sent it (false:
    /// the connection failed before any answer).
    Status {
        code: Code,
        message: String,
        reached: bool,
    },
    /// A failure on this side: a file, a broken stream, a form field, a setting.
    Local(String),
}

#[derive(Debug, Clone, PartialEq)]
pub struct ViewerError {
    /// What was being done, as a person would say it ("Rating the generation").
    pub action: String,
    /// The server's URL, for the words of an unreachable or unauthorised server.
    pub server: String,
    pub problem: Problem,
}

impl ViewerError {
    pub fn status(server: &str, action: &str, s: &Status) -> Self {
        Self {
            action: action.to_string(),
            server: server.to_string(),
            problem: Problem::Status {
                code: s.code(),
                message: s.message().to_string(),
                // tonic attaches the transport's error as the source; a status the
                // server sent has none.
                reached: std::error::Error::source(s).is_none(),
            },
        }
    }

    pub fn local(action: &str, message: impl Into<String>) -> Self {
        Self {
            action: action.to_string(),
            server: String::new(),
            problem: Problem::Local(message.into()),
        }
    }

    /// True when the server answered (it is up, and said no or not yet).
    pub fn reached(&self) -> bool {
        matches!(self.problem, Problem::Status { reached: true, .. })
    }

    pub fn code(&self) -> Option<Code> {
        match &self.problem {
            Problem::Status { code, .. } => Some(*code),
            Problem::Local(_) => None,
        }
    }

    /// The place in a file the server's message names ("..., line 3, column 7: ..."),
    /// as the BVH reader reports a malformed file.
    pub fn location(&self) -> Option<(u32, u32)> {
        let Problem::Status { message, .. } = &self.problem else {
            return None;
        };
        let number_after = |key: &str| -> Option<u32> {
            let at = message.find(key)? + key.len();
            let digits: String = message[at..]
                .chars()
                .skip_while(|c| *c == ' ')
                .take_while(char::is_ascii_digit)
                .collect();
            digits.parse().ok()
        };
        Some((number_after("line")?, number_after("column")?))
    }

    /// The words a person can act on.
    pub fn words(&self) -> String {
        let what = &self.action;
        let (code, msg, reached) = match &self.problem {
            Problem::Local(m) => return format!("{what}: {m}"),
            Problem::Status {
                code,
                message,
                reached,
            } => (*code, message.as_str(), *reached),
        };
        let server = &self.server;
        match code {
            // Up, but not ready (e.g. still preparing the library's tables).
            Code::Unavailable if reached => format!("{what}: the server is not ready yet: {msg}"),
            Code::Unavailable => {
                format!(
                    "Cannot reach the server at {server} ({msg}). Is `iec-motion serve` running?"
                )
            }
            Code::Unauthenticated => format!(
                "The server at {server} wants a token: start the viewer with --token TOKEN ({msg})."
            ),
            Code::PermissionDenied => {
                format!("{what}: the server refused the token or the session secret ({msg}).")
            }
            Code::NotFound => format!("{what}: not found on the server: {msg}"),
            Code::InvalidArgument => match self.location() {
                Some((line, column)) => format!(
                    "{what}: the file is not valid BVH at line {line}, column {column}: {}",
                    reason_after_place(msg)
                ),
                None => format!("{what}: the server rejected the request: {msg}"),
            },
            Code::FailedPrecondition => format!("{what}: not possible now: {msg}"),
            Code::ResourceExhausted => format!("{what}: the server is at a limit: {msg}"),
            Code::DeadlineExceeded => format!("{what}: the server took too long: {msg}"),
            Code::Unimplemented => format!("{what}: this server does not offer it ({msg})."),
            _ => format!("{what} failed ({code:?}): {msg}"),
        }
    }
}

/// "upload.bvh, line 3, column 7: expected a number" -> "expected a number".
fn reason_after_place(msg: &str) -> &str {
    match msg.find("column") {
        Some(i) => match msg[i..].find(": ") {
            Some(j) => &msg[i + j + 2..],
            None => msg,
        },
        None => msg,
    }
}

impl fmt::Display for ViewerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.words())
    }
}

impl std::error::Error for ViewerError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_say_what_to_do() {
        let s = Status::unauthenticated("missing token");
        let w = ViewerError::status("http://h:1", "Rating", &s).words();
        assert!(w.contains("--token"), "{w}");
        let mut s = Status::unavailable("connection refused");
        s.set_source(std::sync::Arc::new(std::io::Error::other("refused")));
        let e = ViewerError::status("http://h:1", "x", &s);
        assert!(e.words().contains("iec-motion serve"));
        assert_eq!(e.code(), Some(Code::Unavailable));
        assert!(!e.reached());
        let busy = Status::unavailable("preparing transitions: 40/100");
        let e = ViewerError::status("http://h:1", "Creating the session", &busy);
        assert!(e.reached());
        assert_eq!(
            e.words(),
            "Creating the session: the server is not ready yet: preparing transitions: 40/100"
        );
    }

    #[test]
    fn a_bvh_error_names_its_line_and_column() {
        let s = Status::invalid_argument("walk.bvh, line 12, column 5: expected a number");
        let e = ViewerError::status("http://h:1", "Uploading walk.bvh", &s);
        assert_eq!(e.location(), Some((12, 5)));
        assert_eq!(
            e.words(),
            "Uploading walk.bvh: the file is not valid BVH at line 12, column 5: expected a number"
        );
        let plain = ViewerError::status("h", "x", &Status::invalid_argument("bad seed"));
        assert_eq!(plain.location(), None);
    }
}
