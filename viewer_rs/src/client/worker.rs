//! The `Worker` that runs the commands, one at a time on each queue: the one
//! call-and-retry every request goes through, the command dispatch, and the heartbeat
//! that shows the connection's state while nothing else is asked.

use std::future::Future;
use std::sync::mpsc;
use std::time::Instant;

use tonic::Status;

use super::connection::{Clients, Config, Svc, Wake};
use super::messages::{Command, Connection, Event, Target};
use super::retry::{self, Tries};
use crate::error::ViewerError;
use crate::pb;
use crate::pb::session_service_client::SessionServiceClient;

/// Whether the heartbeat should ask for the library's preparation progress.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum LibraryPoll {
    Wanted,
    Ready,
    Unimplemented,
}

/// One queue's runner (the session's, or a clone for the library's): the calls of
/// `sessions`, `library` and `streaming` are its methods.
#[derive(Clone)]
pub(super) struct Worker {
    pub(super) clients: Clients,
    /// To the UI; `wake` repaints it after each event.
    pub(super) events: mpsc::Sender<Event>,
    pub(super) wake: Option<Wake>,
    pub(super) cfg: Config,
    /// The session the session calls name (None before a create or resume).
    pub(super) current: Option<pb::SessionRef>,
    /// The state last told to the UI, so that only changes are sent.
    pub(super) connection: Connection,
    pub(super) library_status: LibraryPoll,
}

impl Worker {
    pub(super) fn emit(&self, e: Event) {
        let _ = self.events.send(e);
        if let Some(w) = &self.wake {
            w();
        }
    }

    pub(super) fn set_connection(&mut self, c: Connection) {
        if self.connection != c {
            self.connection = c.clone();
            self.emit(Event::Connection(c));
        }
    }

    pub(super) fn error(&self, action: &str, s: &Status) -> ViewerError {
        ViewerError::status(&self.cfg.server, action, s)
    }

    pub(super) fn session_ref(&self, action: &str) -> Result<pb::SessionRef, ViewerError> {
        self.current.clone().ok_or_else(|| {
            ViewerError::local(action, "no session yet: create one or resume a saved one.")
        })
    }

    /// The one request-and-retry: runs `op` until it succeeds or fails for a reason a
    /// retry cannot cure. `op` gets fresh clients each try and must send the same
    /// request (Rate's request id makes a repeated Rate harmless).
    pub(super) async fn call<T, F, Fut>(
        &mut self,
        action: &str,
        mut op: F,
    ) -> Result<T, ViewerError>
    where
        F: FnMut(Clients) -> Fut,
        Fut: Future<Output = Result<tonic::Response<T>, Status>>,
    {
        let start = Instant::now();
        let mut tries = Tries::default();
        loop {
            match op(self.clients.clone()).await {
                Ok(v) => {
                    self.set_connection(Connection::Connected);
                    return Ok(v.into_inner());
                }
                Err(s) => self.back_off(action, &s, start, &mut tries).await?,
            }
        }
    }

    /// `call` for requests that name the current session: `make` builds the request
    /// from its id and secret.
    pub(super) async fn session_call<R, T, M, F, Fut>(
        &mut self,
        action: &str,
        make: M,
        mut op: F,
    ) -> Result<T, ViewerError>
    where
        R: Clone,
        M: FnOnce(&pb::SessionRef) -> R,
        F: FnMut(SessionServiceClient<Svc>, R) -> Fut,
        Fut: Future<Output = Result<tonic::Response<T>, Status>>,
    {
        let r = self.session_ref(action)?;
        let req = make(&r);
        self.call(action, |c| op(c.sessions, req.clone())).await
    }

    /// After a failure: say what is retried and wait before the next try, or return the
    /// error when no retry can cure it (`retry::kind`) or `give_up_after` has passed.
    pub(super) async fn back_off(
        &mut self,
        action: &str,
        status: &Status,
        start: Instant,
        tries: &mut Tries,
    ) -> Result<(), ViewerError> {
        let err = self.error(action, status);
        let Some(kind) = retry::kind(status) else {
            // The server answered: it is up, whatever it said.
            self.set_connection(Connection::Connected);
            return Err(err);
        };
        if let Some(limit) = self.cfg.give_up_after
            && start.elapsed() > limit
        {
            return Err(err);
        }
        let wait = tries.next_wait();
        self.set_connection(match kind {
            retry::Kind::Reconnect => Connection::Reconnecting(err.words()),
            retry::Kind::Wait => Connection::Waiting(err.words()),
        });
        if kind == retry::Kind::Wait && self.library_status != LibraryPoll::Unimplemented {
            // Its progress, for the top bar, while we wait.
            let _ = self.library_status().await;
        }
        tokio::time::sleep(wait).await;
        Ok(())
    }

    pub(super) async fn handle(&mut self, cmd: Command) {
        let op = cmd.op();
        let result = match cmd {
            Command::ListMotions => self.list_motions().await,
            Command::LibraryStatus => self.library_status().await,
            Command::Identify(legacy) => self.identify(legacy).await,
            Command::Create(req) => self.create(*req).await,
            Command::Resume { session_id, secret } => self.resume(session_id, secret).await,
            Command::ListSaved(refs) => self.list_saved(refs).await,
            Command::View(g) => self.stream_generation(Target::Current, g).await,
            Command::FetchBest(g) => self.stream_generation(Target::Best, Some(g)).await,
            Command::Preview(motion_id) => self.preview(motion_id).await,
            Command::Rate {
                generation_id,
                scores,
                levels,
                request_id,
            } => self.rate(generation_id, scores, levels, request_id).await,
            Command::Branch(g) => self.branch(g).await,
            Command::Export {
                generation_id,
                candidate_index,
                dir,
            } => self.export(generation_id, candidate_index, dir).await,
            Command::Upload(paths) => self.upload(paths).await,
            Command::RemoveMotion(id) => self.remove_motion(id).await,
            Command::Delete { session_id, secret } => self.delete(session_id, secret).await,
        };
        if let Err(e) = result {
            self.emit(Event::Error(op, e));
        }
    }

    pub(super) async fn heartbeat(&mut self) {
        let was_down = matches!(
            self.connection,
            Connection::Reconnecting(_) | Connection::Waiting(_)
        );
        let probe = match &self.current {
            Some(r) => {
                let r = r.clone();
                let mut s = self.clients.sessions.clone();
                s.get_session(r).await.map(|resp| Some(resp.into_inner()))
            }
            None => {
                let mut l = self.clients.library.clone();
                l.list_motions(pb::ListMotionsRequest::default())
                    .await
                    .map(|_| None)
            }
        };
        match probe {
            Ok(state) => {
                self.set_connection(Connection::Connected);
                if was_down && let (Some(state), Some(r)) = (state, &self.current) {
                    // The server came back: show its view of the session again.
                    let secret = r.secret.clone();
                    self.emit(Event::Session {
                        state: Box::new(state),
                        secret,
                        created: false,
                    });
                }
                if self.library_status == LibraryPoll::Wanted {
                    let _ = self.library_status().await;
                }
            }
            Err(s) => {
                let words = self.error("Checking the server", &s).words();
                self.set_connection(match retry::kind(&s) {
                    Some(retry::Kind::Reconnect) => Connection::Reconnecting(words),
                    Some(retry::Kind::Wait) => Connection::Waiting(words),
                    // It said no: it is up.
                    None => Connection::Connected,
                });
            }
        }
    }
}
