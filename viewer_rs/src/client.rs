//! The gRPC side: a tokio runtime on its own thread, fed commands through a channel and
//! answering with events, so the UI thread never waits on the network.
//!
//! A server that goes away (restart, crash) is retried with backoff; the session id and
//! secret are all it takes to carry on, since the server persists sessions. Every call
//! goes through one helper (`Worker::call`, and `Worker::session_call` for the calls that
//! name the session), and every failure comes back as a typed `ViewerError`.
//!
//! Where each part is:
//!
//! - `messages`: what the UI sends (`Command`) and hears back (`Event`, `Connection`);
//! - `connection`: the server's address, TLS and token, and `spawn`, which starts the
//!   network thread with its two queues (the session's and the library's);
//! - `worker`: the `Worker` that runs each command, its one call-and-retry and the
//!   heartbeat; `retry`: which failures are tried again and when;
//! - `sessions`, `library`, `streaming`: the calls themselves, by service;
//! - `names`: file names and request ids made safe on this side.

mod connection;
mod library;
mod messages;
mod names;
pub mod retry;
mod sessions;
mod streaming;
mod worker;

pub use connection::{Config, Handle, Tls, Wake, spawn};
pub use messages::{Command, Connection, Event, Op, Target};
pub use names::{request_id, safe_filename, upload_name};
