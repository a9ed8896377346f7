//! The session service's calls: the server's identity, create, resume, list, rate,
//! branch, export and delete.

use std::path::PathBuf;
use std::time::Instant;

use tonic::Code;

use super::messages::{Event, Target};
use super::names::safe_filename;
use super::worker::{LibraryPoll, Worker};
use crate::error::ViewerError;
use crate::pb;

impl Worker {
    /// The server's identity, then which of `legacy` it holds. Waits (with the usual
    /// retries) for a server that is not up yet; a server without GetLibraryStatus has
    /// no identity.
    pub(super) async fn identify(
        &mut self,
        mut legacy: Vec<pb::SessionRef>,
    ) -> Result<(), ViewerError> {
        let status = self
            .call("Connecting to the server", |mut c| async move {
                c.library
                    .get_library_status(pb::GetLibraryStatusRequest::default())
                    .await
            })
            .await;
        let server_id = match status {
            Ok(st) => {
                self.library_status = if st.ready {
                    LibraryPoll::Ready
                } else {
                    LibraryPoll::Wanted
                };
                let id = st.server_id.clone();
                self.emit(Event::LibraryStatus(Some(st)));
                Some(id).filter(|id| !id.is_empty())
            }
            Err(e) if e.code() == Some(Code::Unimplemented) => {
                self.library_status = LibraryPoll::Unimplemented;
                self.emit(Event::LibraryStatus(None));
                None
            }
            Err(e) => return Err(e),
        };
        let mut known = Vec::new();
        if server_id.is_some() && !legacy.is_empty() {
            // The server's limit on refs a call; the newest come first.
            legacy.truncate(100);
            let req = pb::ListSessionsRequest {
                sessions: legacy,
                ..Default::default()
            };
            // Best effort: without the answer, only the entries saved at this URL move.
            if let Ok(resp) = self
                .call("Listing saved sessions", |mut c| {
                    let req = req.clone();
                    async move { c.sessions.list_sessions(req).await }
                })
                .await
            {
                known = resp.sessions;
            }
        }
        self.emit(Event::Identity { server_id, known });
        Ok(())
    }

    pub(super) async fn create(
        &mut self,
        req: pb::CreateSessionRequest,
    ) -> Result<(), ViewerError> {
        let action = "Creating the session";
        let resp = self
            .call(action, |mut c| {
                let req = req.clone();
                async move { c.sessions.create_session(req).await }
            })
            .await?;
        let state = resp.session.ok_or_else(|| {
            ViewerError::local(action, "the server created a session but sent no state")
        })?;
        self.current = Some(pb::SessionRef {
            session_id: state.session_id.clone(),
            secret: resp.secret.clone(),
            ..Default::default()
        });
        self.emit(Event::Session {
            state: Box::new(state),
            secret: resp.secret,
            created: true,
        });
        self.stream_generation(Target::Current, None).await
    }

    pub(super) async fn refresh(&mut self) -> Result<(), ViewerError> {
        let state = self
            .session_call("Loading the session", Clone::clone, |mut s, r| async move {
                s.get_session(r).await
            })
            .await?;
        let secret = self
            .current
            .as_ref()
            .map(|r| r.secret.clone())
            .unwrap_or_default();
        self.emit(Event::Session {
            state: Box::new(state),
            secret,
            created: false,
        });
        Ok(())
    }

    pub(super) async fn rate(
        &mut self,
        generation_id: u32,
        scores: Vec<u32>,
        levels: Vec<i32>,
        request_id: String,
    ) -> Result<(), ViewerError> {
        let t0 = Instant::now();
        let result = self
            .session_call(
                "Rating the generation",
                |r| pb::RateRequest {
                    session_id: r.session_id.clone(),
                    secret: r.secret.clone(),
                    generation_id,
                    scores,
                    levels,
                    request_id,
                    ..Default::default()
                },
                |mut s, req| async move { s.rate(req).await },
            )
            .await;
        let info = match result {
            Ok(info) => info,
            Err(e) => {
                // A server without idempotent Rate refuses the retry of a Rate it made
                // durable just before it went away; show where the session now is.
                self.refresh().await?;
                return Err(e);
            }
        };
        if std::env::var_os("IEC_MOTION_VIEWER_TRACE").is_some() {
            eprintln!("rate rpc {:?}", t0.elapsed());
        }
        // Stream at once (the figure that matters is Evolve to first frame); the UI
        // learns the new generation from this event, the full state follows.
        self.emit(Event::Advanced {
            rated: generation_id,
            next: Box::new(info.clone()),
        });
        self.stream_generation(Target::Current, Some(info.generation_id))
            .await?;
        self.refresh().await
    }

    pub(super) async fn branch(&mut self, generation_id: u32) -> Result<(), ViewerError> {
        let info = self
            .session_call(
                "Branching",
                |r| pb::BranchRequest {
                    session_id: r.session_id.clone(),
                    secret: r.secret.clone(),
                    generation_id,
                    ..Default::default()
                },
                |mut s, req| async move { s.branch(req).await },
            )
            .await?;
        self.emit(Event::Advanced {
            rated: u32::MAX,
            next: Box::new(info.clone()),
        });
        self.stream_generation(Target::Current, Some(info.generation_id))
            .await?;
        self.refresh().await
    }

    pub(super) async fn export(
        &mut self,
        generation_id: u32,
        candidate_index: u32,
        dir: PathBuf,
    ) -> Result<(), ViewerError> {
        let action = "Exporting the candidate";
        let resp = self
            .session_call(
                action,
                |r| pb::CandidateRef {
                    session_id: r.session_id.clone(),
                    secret: r.secret.clone(),
                    generation_id,
                    candidate_index,
                    ..Default::default()
                },
                |mut s, req| async move { s.export_candidate(req).await },
            )
            .await?;
        let name = safe_filename(&resp.filename, generation_id, candidate_index);
        let path = dir.join(name);
        std::fs::create_dir_all(&dir)
            .and_then(|_| std::fs::write(&path, resp.bvh.as_bytes()))
            .map_err(|e| {
                ViewerError::local(action, format!("cannot write {}: {e}", path.display()))
            })?;
        self.emit(Event::Exported(path));
        Ok(())
    }

    pub(super) async fn resume(
        &mut self,
        session_id: String,
        secret: String,
    ) -> Result<(), ViewerError> {
        self.current = Some(pb::SessionRef {
            session_id,
            secret,
            ..Default::default()
        });
        match self.refresh().await {
            Ok(()) => self.stream_generation(Target::Current, None).await,
            Err(e) => {
                self.current = None;
                Err(e)
            }
        }
    }

    /// The states of saved sessions, for the resume list.
    pub(super) async fn list_saved(
        &mut self,
        refs: Vec<pb::SessionRef>,
    ) -> Result<(), ViewerError> {
        let req = pb::ListSessionsRequest {
            sessions: refs,
            ..Default::default()
        };
        let resp = self
            .call("Listing saved sessions", |mut c| {
                let req = req.clone();
                async move { c.sessions.list_sessions(req).await }
            })
            .await?;
        self.emit(Event::Saved(resp.sessions));
        Ok(())
    }

    pub(super) async fn delete(
        &mut self,
        session_id: String,
        secret: String,
    ) -> Result<(), ViewerError> {
        let req = pb::SessionRef {
            session_id: session_id.clone(),
            secret,
            ..Default::default()
        };
        self.call("Deleting the session", |mut c| {
            let req = req.clone();
            async move { c.sessions.delete_session(req).await }
        })
        .await?;
        if self.current.as_ref().map(|c| &c.session_id) == Some(&session_id) {
            self.current = None;
        }
        self.emit(Event::Deleted(session_id));
        Ok(())
    }
}
