//! What the person's actions do: start, resume, create, rate and evolve, branch, pin,
//! export, preview, upload, and the playback clock. Each changes the state and queues
//! the commands it needs.

use std::path::PathBuf;
use std::time::Instant;

use super::library::Preview;
use super::state::State;
use crate::client::{self, Command};
use crate::error::ViewerError;
use crate::model::{Candidate, Generation};
use crate::pb;
use crate::saved;

impl State {
    /// The window's first start: the session asked for, else the newest saved one of
    /// this server, else a new generate session on the default library with a hint
    /// saying what to do, so a first start lands in a session without a click. Waits
    /// for the server's identity (the grid shows the library's preparation meanwhile).
    pub fn start(&mut self, resume: Option<&str>) {
        if !self.net.identified {
            self.pending_start = Some(resume.map(str::to_string));
            self.session.busy = true;
            return;
        }
        match resume {
            Some(r) => self.resume_saved(r),
            None if self.saved.file.for_server(&self.net.key).next().is_some() => {
                self.start_fallback = true;
                self.resume_saved("last")
            }
            None => {
                self.messages.hint = true;
                self.create_session();
            }
        }
    }

    /// retrieve: pins candidate `index` of generation `generation_id` as "the one"
    /// (None: unpins, and the best rated takes the cell again). Saved with the session,
    /// so a resume shows it again.
    pub fn pin(&mut self, pin: Option<(u32, u32)>) {
        self.session.pin = pin;
        self.update_best();
        let Some(id) = self.session.state.as_ref().map(|s| s.session_id.clone()) else {
            return;
        };
        if let Some(s) = self
            .saved
            .file
            .sessions
            .iter_mut()
            .find(|s| s.session_id == id)
        {
            s.pinned = pin.map(|(g, i)| [g, i]);
            if self.persist
                && let Err(e) = saved::store(&self.saved.path, &self.saved.file)
            {
                self.error(ViewerError::local("Saving the pinned result", e));
            }
        }
    }

    /// Resumes a session from the saved-sessions file: by id (or its first characters),
    /// or "last" for the newest one of this server.
    pub fn resume_saved(&mut self, which: &str) {
        let found = self
            .saved
            .file
            .for_server(&self.net.key)
            .find(|s| which == "last" || s.session_id.starts_with(which))
            .cloned();
        match found {
            Some(s) => self.resume(s.session_id, s.secret),
            None => {
                let e = ViewerError::local(
                    "Resuming",
                    format!(
                        "no saved session '{which}' for {} in {}.",
                        self.net.server,
                        self.saved.path.display()
                    ),
                );
                self.error(e);
            }
        }
    }

    pub fn resume(&mut self, session_id: String, secret: String) {
        self.session.busy = true;
        self.library.preview = None;
        self.send(Command::Resume { session_id, secret });
    }

    pub fn create_session(&mut self) {
        match self.form.request() {
            Ok(req) => {
                self.session.busy = true;
                self.session.generation = None;
                self.library.preview = None;
                self.send(Command::Create(Box::new(req)));
            }
            Err(e) => self.error(ViewerError::local("Creating the session", e)),
        }
    }

    /// Sends the ratings (unrated cells as the middle of the scale) and breeds the next
    /// generation; nothing when the shown generation cannot be rated.
    pub fn evolve(&mut self) {
        if !self.can_rate() {
            return;
        }
        let Some(g) = &self.session.generation else {
            return;
        };
        let n = g.candidate_count as usize;
        let (scores, levels) = self
            .scale()
            .ratings(&self.session.scores, &self.session.levels, n);
        let generation_id = g.generation_id;
        self.session.busy = true;
        self.session.evolving_since = Some((Instant::now(), generation_id));
        self.session.pending_rate = Some((generation_id, scores.clone(), levels.clone()));
        self.messages.hint = false;
        self.send(Command::Rate {
            generation_id,
            scores,
            levels,
            request_id: client::request_id(),
        });
    }

    /// Rates cell `cell` (generate / edit), if the shown generation can be rated.
    pub fn set_score(&mut self, cell: usize, score: u32) {
        if self.can_rate() && cell < self.session.scores.len() {
            self.session.scores[cell] = score;
        }
    }

    /// Makes an unrated copy of generation `g` the current one and shows it.
    pub fn branch(&mut self, g: u32) {
        self.session.busy = true;
        self.send(Command::Branch(g));
    }

    pub fn view_generation(&mut self, g: u32) {
        self.library.preview = None;
        self.send(Command::View(Some(g)));
    }

    pub fn export(&mut self, generation_id: u32, candidate: usize) {
        self.send(Command::Export {
            generation_id,
            candidate_index: candidate as u32,
            dir: PathBuf::from(&self.view.export_dir),
        });
    }

    pub fn preview(&mut self, motion: &pb::MotionInfo) {
        self.library.preview = Some(Preview {
            motion_id: motion.id.clone(),
            name: motion.name.clone(),
            generation: None,
        });
        self.send(Command::Preview(motion.id.clone()));
    }

    pub fn upload(&mut self, paths: Vec<PathBuf>) {
        if paths.is_empty() {
            return;
        }
        self.library.uploading += paths.len();
        self.send(Command::Upload(paths));
    }

    /// Asks for the system's file dialog (the window opens it on its own thread: it
    /// blocks); what the person picks is uploaded.
    pub fn pick_and_upload(&mut self) {
        self.pick_files = true;
    }

    pub fn remove_motion(&mut self, id: &str) {
        self.send(Command::RemoveMotion(id.to_string()));
    }

    /// The loop length: the longest of what is on screen.
    pub(super) fn duration(&self) -> f64 {
        if let Some(p) = &self.library.preview {
            return p
                .generation
                .as_ref()
                .map(Generation::duration)
                .unwrap_or(0.0);
        }
        let g = self
            .session
            .generation
            .as_ref()
            .map(Generation::duration)
            .unwrap_or(0.0);
        let b = self
            .best
            .as_ref()
            .and_then(|b| b.candidate.as_ref())
            .map(Candidate::duration)
            .unwrap_or(0.0);
        g.max(b)
    }

    pub fn advance_time(&mut self, dt: f64) {
        let dur = self.duration();
        if self.view.play.playing {
            self.view.play.time += dt * self.view.play.speed;
        }
        if dur > 0.0 {
            self.view.play.time = self.view.play.time.rem_euclid(dur);
        }
    }
}
