//! The messages between the UI and the network thread: the commands it runs, which
//! command a failure came from, the state of the connection and the events it answers
//! with.

use std::path::PathBuf;

use crate::error::ViewerError;
use crate::pb;

/// Where a stream's chunks go: the shown generation, the pinned best candidate, or the
/// library preview.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    Current,
    Best,
    Preview,
}

#[derive(Debug, Clone)]
pub enum Command {
    ListMotions,
    LibraryStatus,
    /// Learns the server's identity (`LibraryStatus.server_id`) and which of these
    /// saved sessions (entries without an identity yet) it holds: `Event::Identity`.
    Identify(Vec<pb::SessionRef>),
    Create(Box<pb::CreateSessionRequest>),
    Resume {
        session_id: String,
        secret: String,
    },
    /// States of saved sessions, for the resume list.
    ListSaved(Vec<pb::SessionRef>),
    /// Streams a generation of the current session (None: its current one).
    View(Option<u32>),
    /// Streams a generation for its best candidate (the UI keeps only that one).
    FetchBest(u32),
    /// Streams a library motion for the preview.
    Preview(String),
    Rate {
        generation_id: u32,
        scores: Vec<u32>,
        levels: Vec<i32>,
        /// Sent with every try, so a retry after a lost reply is the same Rate.
        request_id: String,
    },
    Branch(u32),
    Export {
        generation_id: u32,
        candidate_index: u32,
        dir: PathBuf,
    },
    Upload(Vec<PathBuf>),
    RemoveMotion(String),
    Delete {
        session_id: String,
        secret: String,
    },
}

/// Which command a failure came from, so the UI undoes what that command began (an
/// upload's count, a session's busy state) without reading the error's words.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    ListMotions,
    LibraryStatus,
    Identify,
    Create,
    Resume,
    ListSaved,
    View,
    FetchBest,
    Preview,
    Rate,
    Branch,
    Export,
    Upload,
    RemoveMotion,
    Delete,
    /// The network thread itself (it could not start).
    Network,
}

impl Op {
    /// The commands that make the session busy until they are answered.
    pub fn is_session_change(self) -> bool {
        matches!(
            self,
            Op::Create | Op::Resume | Op::Rate | Op::Branch | Op::View
        )
    }
}

impl Command {
    pub fn op(&self) -> Op {
        match self {
            Command::ListMotions => Op::ListMotions,
            Command::LibraryStatus => Op::LibraryStatus,
            Command::Identify(_) => Op::Identify,
            Command::Create(_) => Op::Create,
            Command::Resume { .. } => Op::Resume,
            Command::ListSaved(_) => Op::ListSaved,
            Command::View(_) => Op::View,
            Command::FetchBest(_) => Op::FetchBest,
            Command::Preview(_) => Op::Preview,
            Command::Rate { .. } => Op::Rate,
            Command::Branch(_) => Op::Branch,
            Command::Export { .. } => Op::Export,
            Command::Upload(_) => Op::Upload,
            Command::RemoveMotion(_) => Op::RemoveMotion,
            Command::Delete { .. } => Op::Delete,
        }
    }

    /// Calls about the library alone: they run on their own queue beside the session's,
    /// so a preview or an upload never waits behind a session call (a CreateSession may
    /// wait for a transition table for a long while).
    pub(super) fn is_library(&self) -> bool {
        matches!(
            self,
            Command::ListMotions
                | Command::Preview(_)
                | Command::Upload(_)
                | Command::RemoveMotion(_)
        )
    }
}

#[derive(Debug, Clone, PartialEq)]
pub enum Connection {
    Connecting,
    Connected,
    Reconnecting(String),
    /// The server answers but is not ready or busy (UNAVAILABLE from the server itself,
    /// e.g. while it prepares the library, or with a full queue): the call is retried.
    Waiting(String),
}

#[derive(Debug)]
pub enum Event {
    Connection(Connection),
    Motions(Vec<pb::MotionInfo>),
    /// None: the server has no GetLibraryStatus (older servers); nothing to show.
    LibraryStatus(Option<pb::LibraryStatus>),
    /// The session's state after create, resume, rate, branch or a reconnect.
    Session {
        state: Box<pb::SessionState>,
        secret: String,
        created: bool,
    },
    Saved(Vec<pb::SessionState>),
    /// The server's identity (None: it has none; saved sessions are keyed by its URL)
    /// and the states of the identity-less saved sessions it holds.
    Identity {
        server_id: Option<String>,
        known: Vec<pb::SessionState>,
    },
    /// A generation was rated (or branched from) and `next` is the session's current one.
    Advanced {
        rated: u32,
        next: Box<pb::GenerationInfo>,
    },
    StreamStart(Target, u32),
    Chunk(Target, Box<pb::MotionChunk>),
    StreamEnd(Target, u32),
    Exported(PathBuf),
    Uploaded(Box<pb::MotionInfo>),
    Removed(String),
    Deleted(String),
    /// A command failed; `op` says which.
    Error(Op, ViewerError),
}
