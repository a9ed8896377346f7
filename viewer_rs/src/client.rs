//! The gRPC side: a tokio runtime on its own thread, fed commands through a channel and
//! answering with events, so the UI thread never waits on the network.
//!
//! A server that goes away (restart, crash) is retried with backoff; the session id and
//! secret are all it takes to carry on, since the server persists sessions.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use tokio::sync::mpsc as tmpsc;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Status};

use crate::pb;
use crate::pb::library_service_client::LibraryServiceClient;
use crate::pb::session_service_client::SessionServiceClient;

/// Long motions come in chunks, but a whole BVH export is one message.
const MAX_MESSAGE: usize = 256 * 1024 * 1024;

#[derive(Debug, Clone)]
pub enum Command {
    ListMotions,
    Create(Box<pb::CreateSessionRequest>),
    Resume {
        session_id: String,
        secret: String,
    },
    /// States of saved sessions, for the resume list.
    ListSaved(Vec<pb::SessionRef>),
    /// Streams a generation of the current session (None: its current one).
    View(Option<u32>),
    Rate {
        generation_id: u32,
        scores: Vec<u32>,
        levels: Vec<i32>,
    },
    Branch(u32),
    Export {
        generation_id: u32,
        candidate_index: u32,
        dir: PathBuf,
    },
    Delete {
        session_id: String,
        secret: String,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum Connection {
    Connecting,
    Connected,
    Reconnecting(String),
}

#[derive(Debug)]
pub enum Event {
    Connection(Connection),
    Motions(Vec<pb::MotionInfo>),
    /// The session's state after create, resume, rate, branch or a reconnect.
    Session {
        state: Box<pb::SessionState>,
        secret: String,
        created: bool,
    },
    Saved(Vec<pb::SessionState>),
    /// A generation was rated (or branched from) and `next` is the session's current one.
    Advanced {
        rated: u32,
        next: Box<pb::GenerationInfo>,
    },
    StreamStart(u32),
    Chunk(Box<pb::MotionChunk>),
    StreamEnd(u32),
    Exported(PathBuf),
    Deleted(String),
    /// A failure, already in plain words.
    Error(String),
}

#[derive(Clone)]
pub struct Config {
    pub server: String,
    pub token: Option<String>,
    /// How long to keep retrying an unreachable server before giving up on a command;
    /// None = forever (the interactive viewer).
    pub give_up_after: Option<Duration>,
}

pub struct Handle {
    pub tx: tmpsc::UnboundedSender<Command>,
    pub rx: mpsc::Receiver<Event>,
}

pub type Wake = Arc<dyn Fn() + Send + Sync>;

#[derive(Clone)]
struct Auth(Option<MetadataValue<Ascii>>);

impl tonic::service::Interceptor for Auth {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

type Svc = InterceptedService<Channel, Auth>;

/// Starts the client thread. `wake` is called after each event (to repaint the UI).
pub fn spawn(cfg: Config, wake: Option<Wake>) -> Result<Handle, String> {
    let endpoint = Endpoint::from_shared(cfg.server.clone())
        .map_err(|e| {
            format!(
                "'{}' is not a server URL ({e}); use e.g. http://127.0.0.1:50051",
                cfg.server
            )
        })?
        .connect_timeout(Duration::from_secs(2))
        .tcp_nodelay(true);
    let auth = match &cfg.token {
        Some(t) => Some(
            format!("Bearer {t}")
                .parse::<MetadataValue<Ascii>>()
                .map_err(|_| "the token must be printable ASCII".to_string())?,
        ),
        None => None,
    };
    let (tx, mut crx) = tmpsc::unbounded_channel::<Command>();
    let (etx, rx) = mpsc::channel::<Event>();
    std::thread::Builder::new()
        .name("grpc-client".into())
        .spawn(move || {
            let rt = match tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            {
                Ok(rt) => rt,
                Err(e) => {
                    let _ = etx.send(Event::Error(format!(
                        "cannot start the network thread: {e}"
                    )));
                    return;
                }
            };
            rt.block_on(async move {
                // connect_lazy: the channel (re)connects on demand, so a restarted server
                // is picked up by the next call.
                let channel = endpoint.connect_lazy();
                let mut w = Worker {
                    sessions: SessionServiceClient::with_interceptor(
                        channel.clone(),
                        Auth(auth.clone()),
                    )
                    .max_decoding_message_size(MAX_MESSAGE)
                    .max_encoding_message_size(MAX_MESSAGE),
                    library: LibraryServiceClient::with_interceptor(channel, Auth(auth))
                        .max_decoding_message_size(MAX_MESSAGE)
                        .max_encoding_message_size(MAX_MESSAGE),
                    events: etx,
                    wake,
                    cfg,
                    current: None,
                    connection: Connection::Connecting,
                };
                w.emit(Event::Connection(Connection::Connecting));
                loop {
                    let cmd = tokio::time::timeout(Duration::from_millis(1500), crx.recv()).await;
                    match cmd {
                        Ok(Some(cmd)) => w.handle(cmd).await,
                        Ok(None) => break,
                        Err(_) => w.heartbeat().await,
                    }
                }
            });
        })
        .map_err(|e| format!("cannot start the network thread: {e}"))?;
    Ok(Handle { tx, rx })
}

struct Worker {
    sessions: SessionServiceClient<Svc>,
    library: LibraryServiceClient<Svc>,
    events: mpsc::Sender<Event>,
    wake: Option<Wake>,
    cfg: Config,
    current: Option<pb::SessionRef>,
    connection: Connection,
}

/// True for failures that a reconnect can cure.
fn transient(s: &Status) -> bool {
    matches!(s.code(), Code::Unavailable)
        || (s.code() == Code::Unknown && s.message().contains("transport"))
}

/// A status in words a person can act on.
pub fn plain_words(server: &str, what: &str, s: &Status) -> String {
    let msg = s.message();
    match s.code() {
        Code::Unavailable => {
            format!("Cannot reach the server at {server} ({msg}). Is `iec-motion serve` running?")
        }
        Code::Unauthenticated => format!(
            "The server at {server} wants a token: start the viewer with --token TOKEN ({msg})."
        ),
        Code::PermissionDenied => {
            format!("{what}: the server refused the token or the session secret ({msg}).")
        }
        Code::NotFound => format!("{what}: not found on the server: {msg}"),
        Code::InvalidArgument => format!("{what}: the server rejected the request: {msg}"),
        Code::FailedPrecondition => format!("{what}: not possible now: {msg}"),
        Code::ResourceExhausted => format!("{what}: the server is at a limit: {msg}"),
        Code::DeadlineExceeded => format!("{what}: the server took too long: {msg}"),
        _ => format!("{what} failed ({:?}): {msg}", s.code()),
    }
}

impl Worker {
    fn emit(&self, e: Event) {
        let _ = self.events.send(e);
        if let Some(w) = &self.wake {
            w();
        }
    }

    fn set_connection(&mut self, c: Connection) {
        if self.connection != c {
            self.connection = c.clone();
            self.emit(Event::Connection(c));
        }
    }

    fn session_ref(&self) -> Result<pb::SessionRef, String> {
        self.current
            .clone()
            .ok_or_else(|| "No session yet: create one or resume a saved one.".to_string())
    }

    /// Runs `op` until it succeeds or fails for a reason a retry cannot cure.
    async fn retry<T, F, Fut>(&mut self, what: &str, mut op: F) -> Result<T, String>
    where
        F: FnMut(SessionServiceClient<Svc>, LibraryServiceClient<Svc>) -> Fut,
        Fut: std::future::Future<Output = Result<T, Status>>,
    {
        let start = Instant::now();
        let mut backoff = Duration::from_millis(100);
        loop {
            match op(self.sessions.clone(), self.library.clone()).await {
                Ok(v) => {
                    self.set_connection(Connection::Connected);
                    return Ok(v);
                }
                Err(s) if transient(&s) => self.back_off(what, &s, start, &mut backoff).await?,
                Err(s) => {
                    self.set_connection(Connection::Connected);
                    return Err(plain_words(&self.cfg.server, what, &s));
                }
            }
        }
    }

    /// After a failure a retry may cure: say so and wait before the next try, or give
    /// up with the words to show once `give_up_after` has passed.
    async fn back_off(
        &mut self,
        what: &str,
        status: &Status,
        start: Instant,
        backoff: &mut Duration,
    ) -> Result<(), String> {
        let words = plain_words(&self.cfg.server, what, status);
        if let Some(limit) = self.cfg.give_up_after
            && start.elapsed() > limit
        {
            return Err(words);
        }
        self.set_connection(Connection::Reconnecting(words));
        tokio::time::sleep(*backoff).await;
        *backoff = (*backoff * 2).min(Duration::from_secs(2));
        Ok(())
    }

    async fn handle(&mut self, cmd: Command) {
        let result = match cmd {
            Command::ListMotions => self.list_motions().await,
            Command::Create(req) => self.create(*req).await,
            Command::Resume { session_id, secret } => {
                self.current = Some(pb::SessionRef {
                    session_id,
                    secret,
                    ..Default::default()
                });
                match self.refresh().await {
                    Ok(()) => self.stream(None).await,
                    Err(e) => {
                        self.current = None;
                        Err(e)
                    }
                }
            }
            Command::ListSaved(refs) => {
                let r = self
                    .retry("Listing saved sessions", |mut s, _| {
                        let refs = refs.clone();
                        async move {
                            s.list_sessions(pb::ListSessionsRequest {
                                sessions: refs,
                                ..Default::default()
                            })
                            .await
                        }
                    })
                    .await;
                r.map(|resp| self.emit(Event::Saved(resp.into_inner().sessions)))
            }
            Command::View(g) => self.stream(g).await,
            Command::Rate {
                generation_id,
                scores,
                levels,
            } => self.rate(generation_id, scores, levels).await,
            Command::Branch(g) => self.branch(g).await,
            Command::Export {
                generation_id,
                candidate_index,
                dir,
            } => self.export(generation_id, candidate_index, dir).await,
            Command::Delete { session_id, secret } => {
                let r = self
                    .retry("Deleting the session", |mut s, _| {
                        let req = pb::SessionRef {
                            session_id: session_id.clone(),
                            secret: secret.clone(),
                            ..Default::default()
                        };
                        async move { s.delete_session(req).await }
                    })
                    .await;
                r.map(|_| {
                    if self.current.as_ref().map(|c| &c.session_id) == Some(&session_id) {
                        self.current = None;
                    }
                    self.emit(Event::Deleted(session_id))
                })
            }
        };
        if let Err(e) = result {
            self.emit(Event::Error(e));
        }
    }

    async fn heartbeat(&mut self) {
        let was_down = matches!(self.connection, Connection::Reconnecting(_));
        let probe = match &self.current {
            Some(r) => {
                let r = r.clone();
                let mut s = self.sessions.clone();
                s.get_session(r).await.map(|resp| Some(resp.into_inner()))
            }
            None => {
                let mut l = self.library.clone();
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
            }
            Err(s) if transient(&s) => {
                let words = plain_words(&self.cfg.server, "Checking the server", &s);
                self.set_connection(Connection::Reconnecting(words));
            }
            Err(_) => self.set_connection(Connection::Connected),
        }
    }

    async fn list_motions(&mut self) -> Result<(), String> {
        let resp = self
            .retry("Listing motions", |_, mut l| async move {
                l.list_motions(pb::ListMotionsRequest::default()).await
            })
            .await?;
        self.emit(Event::Motions(resp.into_inner().motions));
        Ok(())
    }

    async fn create(&mut self, req: pb::CreateSessionRequest) -> Result<(), String> {
        let resp = self
            .retry("Creating the session", |mut s, _| {
                let req = req.clone();
                async move { s.create_session(req).await }
            })
            .await?
            .into_inner();
        let state = resp
            .session
            .ok_or("the server created a session but sent no state")?;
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
        self.stream(None).await
    }

    async fn refresh(&mut self) -> Result<(), String> {
        let r = self.session_ref()?;
        let state = self
            .retry("Loading the session", |mut s, _| {
                let r = r.clone();
                async move { s.get_session(r).await }
            })
            .await?
            .into_inner();
        self.emit(Event::Session {
            state: Box::new(state),
            secret: r.secret,
            created: false,
        });
        Ok(())
    }

    async fn stream(&mut self, generation_id: Option<u32>) -> Result<(), String> {
        let r = self.session_ref()?;
        let start = Instant::now();
        let mut backoff = Duration::from_millis(100);
        loop {
            let req = pb::StreamGenerationRequest {
                session_id: r.session_id.clone(),
                secret: r.secret.clone(),
                generation_id,
                max_frames_per_chunk: 0,
                ..Default::default()
            };
            let mut s = self.sessions.clone();
            let attempt: Result<(), Status> = async {
                let mut stream = s.stream_generation(req).await?.into_inner();
                let mut started = false;
                let mut gen_id = generation_id.unwrap_or(u32::MAX);
                while let Some(chunk) = stream.message().await? {
                    if !started {
                        if std::env::var_os("IEC_MOTION_VIEWER_TRACE").is_some() {
                            eprintln!("first chunk {:?}", start.elapsed());
                        }
                        started = true;
                        gen_id = chunk.generation_id;
                        self.set_connection(Connection::Connected);
                        self.emit(Event::StreamStart(gen_id));
                    }
                    self.emit(Event::Chunk(Box::new(chunk)));
                }
                if started {
                    self.emit(Event::StreamEnd(gen_id));
                }
                Ok(())
            }
            .await;
            match attempt {
                Ok(()) => return Ok(()),
                Err(s) if transient(&s) => {
                    self.back_off("Streaming the generation", &s, start, &mut backoff)
                        .await?
                }
                Err(s) => {
                    return Err(plain_words(
                        &self.cfg.server,
                        "Streaming the generation",
                        &s,
                    ));
                }
            }
        }
    }

    async fn rate(
        &mut self,
        generation_id: u32,
        scores: Vec<u32>,
        levels: Vec<i32>,
    ) -> Result<(), String> {
        let r = self.session_ref()?;
        let req = pb::RateRequest {
            session_id: r.session_id.clone(),
            secret: r.secret.clone(),
            generation_id,
            scores,
            levels,
            ..Default::default()
        };
        let t0 = Instant::now();
        let result = self
            .retry("Rating the generation", |mut s, _| {
                let req = req.clone();
                async move { s.rate(req).await }
            })
            .await;
        let info = match result {
            Ok(info) => info.into_inner(),
            Err(e) => {
                // A rating the server made durable just before it went away looks like a
                // rating of a rated generation on retry; show where the session now is.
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
        self.stream(Some(info.generation_id)).await?;
        self.refresh().await
    }

    async fn branch(&mut self, generation_id: u32) -> Result<(), String> {
        let r = self.session_ref()?;
        let req = pb::BranchRequest {
            session_id: r.session_id.clone(),
            secret: r.secret.clone(),
            generation_id,
            ..Default::default()
        };
        let info = self
            .retry("Branching", |mut s, _| {
                let req = req.clone();
                async move { s.branch(req).await }
            })
            .await?
            .into_inner();
        self.emit(Event::Advanced {
            rated: u32::MAX,
            next: Box::new(info.clone()),
        });
        self.stream(Some(info.generation_id)).await?;
        self.refresh().await
    }

    async fn export(
        &mut self,
        generation_id: u32,
        candidate_index: u32,
        dir: PathBuf,
    ) -> Result<(), String> {
        let r = self.session_ref()?;
        let req = pb::CandidateRef {
            session_id: r.session_id.clone(),
            secret: r.secret.clone(),
            generation_id,
            candidate_index,
            ..Default::default()
        };
        let resp = self
            .retry("Exporting the candidate", |mut s, _| {
                let req = req.clone();
                async move { s.export_candidate(req).await }
            })
            .await?
            .into_inner();
        let name = safe_filename(&resp.filename, generation_id, candidate_index);
        let path = dir.join(name);
        std::fs::create_dir_all(&dir)
            .and_then(|_| std::fs::write(&path, resp.bvh.as_bytes()))
            .map_err(|e| format!("Cannot write {}: {e}", path.display()))?;
        self.emit(Event::Exported(path));
        Ok(())
    }
}

/// The server's suggested name, reduced to one harmless path component.
pub fn safe_filename(suggested: &str, generation_id: u32, candidate_index: u32) -> String {
    let base = suggested.rsplit(['/', '\\']).next().unwrap_or("");
    let cleaned: String = base
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    let cleaned = cleaned.trim_start_matches('.').to_string();
    if cleaned.is_empty() {
        format!("generation{generation_id}_candidate{candidate_index}.bvh")
    } else if cleaned.to_ascii_lowercase().ends_with(".bvh") {
        cleaned
    } else {
        format!("{cleaned}.bvh")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn filenames_stay_in_their_folder() {
        assert_eq!(safe_filename("../../etc/passwd", 1, 2), "passwd.bvh");
        assert_eq!(safe_filename("walk 01.bvh", 1, 2), "walk_01.bvh");
        assert_eq!(safe_filename("", 3, 4), "generation3_candidate4.bvh");
        assert_eq!(safe_filename("..", 3, 4), "generation3_candidate4.bvh");
    }

    #[test]
    fn errors_say_what_to_do() {
        let s = Status::unauthenticated("missing token");
        let w = plain_words("http://h:1", "Rating", &s);
        assert!(w.contains("--token"), "{w}");
        let s = Status::unavailable("connection refused");
        assert!(plain_words("http://h:1", "x", &s).contains("iec-motion serve"));
    }
}
