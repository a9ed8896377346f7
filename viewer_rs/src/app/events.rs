//! What the network thread's events do to the state: `State::apply`.

use super::EngineKind;
use super::rating::best_rated;
use super::state::{Best, SessionView, State};
use crate::client::{Command, Event, Op, Target};
use crate::error::ViewerError;
use crate::model::Generation;
use crate::pb;
use crate::saved::{self, SavedSession, ServerKey};

impl State {
    /// Applies one event from the network thread; returns the commands it calls for
    /// (with any queued before).
    pub fn apply(&mut self, e: Event) -> Vec<Command> {
        self.apply_event(e);
        self.take_commands()
    }

    fn apply_event(&mut self, e: Event) {
        match e {
            Event::Connection(c) => self.net.connection = c,
            Event::Motions(m) => {
                if self.form.edit_motion.is_empty()
                    && let Some(first) = m.first()
                {
                    self.form.edit_motion = first.id.clone();
                }
                self.library.set_motions(m);
            }
            Event::LibraryStatus(s) => match s {
                Some(s) => self.library.status = Some(s),
                None => self.library.status_supported = false,
            },
            Event::Session {
                state,
                secret,
                created,
            } => {
                if created && self.persist {
                    let server_id = match &self.net.key {
                        ServerKey::Id(id) => Some(id.clone()),
                        ServerKey::Url(_) => None,
                    };
                    self.saved.file.upsert(SavedSession {
                        server: self.net.server.clone(),
                        server_id,
                        pinned: None,
                        session_id: state.session_id.clone(),
                        secret: secret.clone(),
                        engine: EngineKind::from_pb(state.engine).name().into(),
                        created_at: state.created_at,
                    });
                    if let Err(e) = saved::store(&self.saved.path, &self.saved.file) {
                        self.error(ViewerError::local("Saving the session", e));
                    }
                }
                let other_session = self
                    .session
                    .state
                    .as_ref()
                    .is_none_or(|s| s.session_id != state.session_id);
                if other_session {
                    self.best = None;
                    self.session.previous = None;
                    self.session.pin = self
                        .saved
                        .file
                        .sessions
                        .iter()
                        .find(|s| s.session_id == state.session_id)
                        .and_then(|s| s.pinned)
                        .map(|[g, i]| (g, i));
                }
                self.saved
                    .states
                    .insert(state.session_id.clone(), (*state).clone());
                self.start_fallback = false;
                self.session.secret = secret;
                self.session.state = Some(*state);
                self.session.pending_rate = None;
                self.sync_ratings_from_state();
                self.update_best();
            }
            Event::Saved(states) => {
                for s in states {
                    self.saved.states.insert(s.session_id.clone(), s);
                }
            }
            Event::Identity { server_id, known } => self.identified(server_id, known),
            Event::Advanced { rated, next } => {
                let pending = self.session.pending_rate.clone();
                if let Some(s) = &mut self.session.state {
                    for g in &mut s.generations {
                        if g.generation_id == rated {
                            g.rated = true;
                            if let Some((id, scores, levels)) = &pending
                                && *id == rated
                            {
                                g.scores = scores.clone();
                                g.levels = levels.clone();
                            }
                        }
                    }
                    s.current_generation_id = next.generation_id;
                    s.generations
                        .retain(|g| g.generation_id != next.generation_id);
                    s.generations.push(*next);
                }
                self.update_best();
            }
            Event::StreamStart(target, id) => self.stream_start(target, id),
            Event::Chunk(target, c) => self.chunk(target, &c),
            Event::StreamEnd(target, id) => match target {
                Target::Current => {
                    if let Some(g) = &mut self.session.generation
                        && g.generation_id == id
                    {
                        g.complete = true;
                    }
                }
                Target::Best => {
                    if let Some(b) = &mut self.best
                        && b.generation_id == id
                        && let Some(g) = b.loading.take()
                    {
                        b.candidate = g.candidates.get(b.index as usize).cloned().flatten();
                    }
                }
                Target::Preview => {
                    if let Some(p) = &mut self.library.preview
                        && let Some(g) = &mut p.generation
                    {
                        g.complete = true;
                    }
                }
            },
            Event::Exported(p) => self.messages.notice = Some(format!("Exported {}", p.display())),
            Event::Uploaded(info) => {
                self.library.uploading = self.library.uploading.saturating_sub(1);
                self.messages.notice = Some(format!("Uploaded {} as {}", info.name, info.id));
            }
            Event::Removed(id) => {
                self.messages.notice = Some(format!("Removed {id}"));
                if self
                    .library
                    .preview
                    .as_ref()
                    .is_some_and(|p| p.motion_id == id)
                {
                    self.library.preview = None;
                }
            }
            Event::Deleted(id) => {
                self.saved.file.remove(&id);
                self.saved.states.remove(&id);
                if let Err(e) = saved::store(&self.saved.path, &self.saved.file) {
                    self.error(ViewerError::local("Saving the session list", e));
                }
                if self
                    .session
                    .state
                    .as_ref()
                    .is_some_and(|s| s.session_id == id)
                {
                    self.session = SessionView::default();
                    self.best = None;
                }
            }
            Event::Error(op, e) => {
                let gone = matches!(
                    e.code(),
                    Some(
                        tonic::Code::NotFound
                            | tonic::Code::PermissionDenied
                            | tonic::Code::InvalidArgument
                    )
                );
                if self.start_fallback && gone {
                    self.start_fallback = false;
                    self.messages.notice = Some(format!(
                        "The last saved session is gone from the server ({}); started a new one.",
                        e.words()
                    ));
                    self.messages.hint = true;
                    self.create_session();
                    return;
                }
                if op == Op::Upload {
                    self.library.uploading = self.library.uploading.saturating_sub(1);
                } else if op.is_session_change() {
                    self.session.busy = false;
                    self.session.evolving_since = None;
                }
                self.error(e);
                if op == Op::Identify {
                    // No identity to be had (e.g. a missing token): go on by the URL,
                    // so the start says what is wrong in its own words too.
                    self.identified(None, Vec::new());
                }
            }
        }
    }

    /// The server's identity is known: its saved sessions are those it holds, the old
    /// URL-keyed ones it proved it has move to it, and a waiting first start goes on.
    fn identified(&mut self, server_id: Option<String>, known: Vec<pb::SessionState>) {
        self.net.key = match server_id {
            Some(id) => {
                let ids: Vec<String> = known.iter().map(|s| s.session_id.clone()).collect();
                if self.saved.file.adopt(&id, &self.net.server, &ids) > 0
                    && self.persist
                    && let Err(e) = saved::store(&self.saved.path, &self.saved.file)
                {
                    self.error(ViewerError::local("Saving the session list", e));
                }
                ServerKey::Id(id)
            }
            None => ServerKey::Url(self.net.server.clone()),
        };
        for s in known {
            self.saved.states.insert(s.session_id.clone(), s);
        }
        self.net.identified = true;
        let refs = self.saved_refs();
        if !refs.is_empty() {
            self.send(Command::ListSaved(refs));
        }
        if let Some(resume) = self.pending_start.take() {
            self.session.busy = false;
            self.start(resume.as_deref());
        }
    }

    fn stream_start(&mut self, target: Target, id: u32) {
        match target {
            Target::Current => {
                let old = self.session.generation.replace(Generation::new(id));
                if old.as_ref().is_some_and(|g| g.generation_id != id) {
                    self.session.previous = old;
                }
                self.view.play.time = 0.0;
                self.session.scores.clear();
                self.session.levels.clear();
                self.session.busy = false;
            }
            Target::Best => {
                if let Some(b) = &mut self.best
                    && b.generation_id == id
                {
                    b.loading = Some(Generation::new(id));
                }
            }
            Target::Preview => {
                if let Some(p) = &mut self.library.preview {
                    p.generation = Some(Generation::new(id));
                    self.view.play.time = 0.0;
                }
            }
        }
    }

    fn chunk(&mut self, target: Target, c: &pb::MotionChunk) {
        let result = match target {
            Target::Current => match &mut self.session.generation {
                Some(g) => {
                    let r = g.apply(c);
                    let n = g.candidate_count as usize;
                    if self.session.scores.len() != n {
                        self.session.scores.resize(n, 0);
                        self.session.levels.resize(n, pb::Level::Normal);
                        self.sync_ratings_from_state();
                    }
                    r
                }
                None => Ok(()),
            },
            Target::Best => match &mut self.best {
                // Only the best candidate's messages are kept.
                Some(b) if c.candidate_index == b.index => match &mut b.loading {
                    Some(g) => g.apply(c),
                    None => Ok(()),
                },
                _ => Ok(()),
            },
            Target::Preview => match self
                .library
                .preview
                .as_mut()
                .and_then(|p| p.generation.as_mut())
            {
                Some(g) => g.apply(c),
                None => Ok(()),
            },
        };
        if let Err(e) = result {
            self.error(ViewerError::local(
                "Reading the stream",
                format!("the server sent a broken stream: {e}"),
            ));
        }
    }

    /// A rated generation shows the ratings it was given.
    fn sync_ratings_from_state(&mut self) {
        let Some(g) = &self.session.generation else {
            return;
        };
        let Some(info) = self.generation_info(g.generation_id).cloned() else {
            return;
        };
        if !info.rated {
            return;
        }
        for (i, s) in info.scores.iter().enumerate() {
            if let Some(d) = self.session.scores.get_mut(i) {
                *d = *s;
            }
        }
        for (i, l) in info.levels.iter().enumerate() {
            if let Some(d) = self.session.levels.get_mut(i) {
                *d = pb::Level::try_from(*l).unwrap_or(pb::Level::Normal);
            }
        }
    }

    /// Finds the best-rated candidate of the session in its state and pins it; its
    /// frames come from memory when it was on screen, else from a stream.
    pub(super) fn update_best(&mut self) {
        let Some(state) = &self.session.state else {
            return;
        };
        let pinned = self.session.pin.map(|(g, i)| {
            let good = state
                .generations
                .iter()
                .find(|x| x.generation_id == g)
                .and_then(|x| x.levels.get(i as usize))
                .is_some_and(|l| *l == pb::Level::Good as i32);
            (g, i, u32::from(good))
        });
        let Some((generation_id, index, score)) = pinned.or_else(|| best_rated(state)) else {
            if self.best.as_ref().is_some_and(|b| b.pinned) {
                self.best = None;
            }
            return;
        };
        if let Some(b) = &mut self.best
            && b.generation_id == generation_id
            && b.index == index
        {
            b.pinned = pinned.is_some();
            b.score = score;
            return;
        }
        let in_memory = [&self.session.generation, &self.session.previous]
            .into_iter()
            .flatten()
            .find(|g| g.generation_id == generation_id && g.complete)
            .and_then(|g| g.candidates.get(index as usize).cloned().flatten());
        let fetch = in_memory.is_none();
        self.best = Some(Best {
            generation_id,
            index,
            score,
            pinned: pinned.is_some(),
            candidate: in_memory,
            loading: None,
        });
        if fetch {
            self.send(Command::FetchBest(generation_id));
        }
    }
}
