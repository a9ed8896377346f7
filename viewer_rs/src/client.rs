//! The gRPC side: a tokio runtime on its own thread, fed commands through a channel and
//! answering with events, so the UI thread never waits on the network.
//!
//! A server that goes away (restart, crash) is retried with backoff; the session id and
//! secret are all it takes to carry on, since the server persists sessions. Every call
//! goes through one helper (`Worker::call`, and `Worker::session_call` for the calls that
//! name the session), and every failure comes back as a typed `ViewerError`.

use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use tokio::sync::mpsc as tmpsc;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};
use tonic::{Code, Status, Streaming};

use crate::error::ViewerError;
use crate::pb;
use crate::pb::library_service_client::LibraryServiceClient;
use crate::pb::session_service_client::SessionServiceClient;

pub mod retry;
use retry::Tries;

/// Long motions come in chunks, but a whole BVH export is one message.
const MAX_MESSAGE: usize = 256 * 1024 * 1024;

/// Frames a second asked of the server. The grid draws each pose interpolated between
/// the two frames around the playback time (model::Candidate::pose_at), so 60 frames a
/// second look the same as a 120 fps capture at any refresh rate, for half the bytes and
/// half the server's work. Positions come as int16 (within 0.08 mm over a 10 m motion):
/// half the bytes again, far below a pixel.
const STREAM_FRAME_RATE: f64 = 60.0;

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
    fn is_library(&self) -> bool {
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
    /// The server answers but is not ready (UNAVAILABLE from the server itself, e.g.
    /// while it prepares the library): the call is retried.
    Waiting(String),
    /// The server answers that it is busy with other requests (RESOURCE_EXHAUSTED): the
    /// call is tried again a few times (`retry::BUSY_RETRIES`) before its error shows.
    Busy(String),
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

/// Files for a TLS connection: the CA that signed the server's certificate, and
/// optionally the viewer's own certificate and key (servers that ask for one).
#[derive(Clone, Debug, Default)]
pub struct Tls {
    pub ca: PathBuf,
    pub cert: Option<PathBuf>,
    pub key: Option<PathBuf>,
}

#[derive(Clone)]
pub struct Config {
    pub server: String,
    pub token: Option<String>,
    pub tls: Option<Tls>,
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

/// Both services over one channel; cheap to clone for each try.
#[derive(Clone)]
struct Clients {
    sessions: SessionServiceClient<Svc>,
    library: LibraryServiceClient<Svc>,
}

fn read(path: &PathBuf, what: &str) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("cannot read the {what} {}: {e}", path.display()))
}

/// The endpoint for `cfg`: plain HTTP/2, or TLS checked against the given CA.
fn endpoint(cfg: &Config) -> Result<Endpoint, String> {
    let url = match (&cfg.tls, cfg.server.strip_prefix("http://")) {
        // TLS needs the https scheme (tonic speaks plaintext to http:// URLs).
        (Some(_), Some(rest)) => format!("https://{rest}"),
        _ => cfg.server.clone(),
    };
    let mut ep = Endpoint::from_shared(url.clone())
        .map_err(|e| format!("'{url}' is not a server URL ({e}); use e.g. http://127.0.0.1:50051"))?
        .connect_timeout(Duration::from_secs(2))
        .tcp_nodelay(true);
    if let Some(tls) = &cfg.tls {
        let mut t = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(
            &tls.ca,
            "CA certificate (--tls-ca)",
        )?));
        match (&tls.cert, &tls.key) {
            (Some(c), Some(k)) => {
                t = t.identity(Identity::from_pem(
                    read(c, "client certificate (--tls-cert)")?,
                    read(k, "client key (--tls-key)")?,
                ))
            }
            (None, None) => {}
            _ => return Err("--tls-cert and --tls-key go together".into()),
        }
        ep = ep
            .tls_config(t)
            .map_err(|e| format!("cannot set up TLS: {e}"))?;
    }
    Ok(ep)
}

/// Starts the client thread. `wake` is called after each event (to repaint the UI).
pub fn spawn(cfg: Config, wake: Option<Wake>) -> Result<Handle, String> {
    let endpoint = endpoint(&cfg)?;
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
                    let _ = etx.send(Event::Error(
                        Op::Network,
                        ViewerError::local("Starting the network thread", e.to_string()),
                    ));
                    return;
                }
            };
            rt.block_on(async move {
                // connect_lazy: the channel (re)connects on demand, so a restarted server
                // is picked up by the next call.
                let channel = endpoint.connect_lazy();
                let mut w = Worker {
                    clients: Clients {
                        sessions: SessionServiceClient::with_interceptor(
                            channel.clone(),
                            Auth(auth.clone()),
                        )
                        .max_decoding_message_size(MAX_MESSAGE)
                        .max_encoding_message_size(MAX_MESSAGE),
                        library: LibraryServiceClient::with_interceptor(channel, Auth(auth))
                            .max_decoding_message_size(MAX_MESSAGE)
                            .max_encoding_message_size(MAX_MESSAGE),
                    },
                    events: etx,
                    wake,
                    cfg,
                    current: None,
                    connection: Connection::Connecting,
                    library_status: LibraryPoll::Wanted,
                };
                w.emit(Event::Connection(Connection::Connecting));
                // The library's queue: in order among themselves, beside the session's.
                let (ltx, mut lrx) = tmpsc::unbounded_channel::<Command>();
                let mut library = w.clone();
                tokio::spawn(async move {
                    while let Some(cmd) = lrx.recv().await {
                        library.handle(cmd).await;
                    }
                });
                loop {
                    let cmd = tokio::time::timeout(Duration::from_millis(1500), crx.recv()).await;
                    match cmd {
                        Ok(Some(cmd)) if cmd.is_library() => {
                            let _ = ltx.send(cmd);
                        }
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

/// Whether the heartbeat should ask for the library's preparation progress.
#[derive(Debug, Clone, Copy, PartialEq)]
enum LibraryPoll {
    Wanted,
    Ready,
    Unimplemented,
}

#[derive(Clone)]
struct Worker {
    clients: Clients,
    events: mpsc::Sender<Event>,
    wake: Option<Wake>,
    cfg: Config,
    current: Option<pb::SessionRef>,
    connection: Connection,
    library_status: LibraryPoll,
}

type Chunks = Result<tonic::Response<Streaming<pb::MotionChunk>>, Status>;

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

    fn error(&self, action: &str, s: &Status) -> ViewerError {
        ViewerError::status(&self.cfg.server, action, s)
    }

    fn session_ref(&self, action: &str) -> Result<pb::SessionRef, ViewerError> {
        self.current.clone().ok_or_else(|| {
            ViewerError::local(action, "no session yet: create one or resume a saved one.")
        })
    }

    /// The one request-and-retry: runs `op` until it succeeds or fails for a reason a
    /// retry cannot cure. `op` gets fresh clients each try and must send the same
    /// request (Rate's request id makes a repeated Rate harmless).
    async fn call<T, F, Fut>(&mut self, action: &str, mut op: F) -> Result<T, ViewerError>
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
    async fn session_call<R, T, M, F, Fut>(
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
    /// error when no retry can cure it (`retry::kind`), the server stayed busy, or
    /// `give_up_after` has passed.
    async fn back_off(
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
        let Some(wait) = tries.next(kind) else {
            self.set_connection(Connection::Connected);
            return Err(err);
        };
        self.set_connection(match kind {
            retry::Kind::Reconnect => Connection::Reconnecting(err.words()),
            retry::Kind::Wait => Connection::Waiting(err.words()),
            retry::Kind::Busy => Connection::Busy(format!(
                "{} (try {} of {})",
                err.words(),
                tries.busy + 1,
                retry::BUSY_RETRIES + 1
            )),
        });
        if kind == retry::Kind::Wait && self.library_status != LibraryPoll::Unimplemented {
            // Its progress, for the top bar, while we wait.
            let _ = self.library_status().await;
        }
        tokio::time::sleep(wait).await;
        Ok(())
    }

    async fn handle(&mut self, cmd: Command) {
        let op = cmd.op();
        let result = match cmd {
            Command::ListMotions => self.list_motions().await,
            Command::LibraryStatus => self.library_status().await,
            Command::Identify(legacy) => self.identify(legacy).await,
            Command::Create(req) => self.create(*req).await,
            Command::Resume { session_id, secret } => {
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
            Command::ListSaved(refs) => {
                let req = pb::ListSessionsRequest {
                    sessions: refs,
                    ..Default::default()
                };
                self.call("Listing saved sessions", |mut c| {
                    let req = req.clone();
                    async move { c.sessions.list_sessions(req).await }
                })
                .await
                .map(|resp| self.emit(Event::Saved(resp.sessions)))
            }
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
            Command::Delete { session_id, secret } => {
                let req = pb::SessionRef {
                    session_id: session_id.clone(),
                    secret,
                    ..Default::default()
                };
                self.call("Deleting the session", |mut c| {
                    let req = req.clone();
                    async move { c.sessions.delete_session(req).await }
                })
                .await
                .map(|_| {
                    if self.current.as_ref().map(|c| &c.session_id) == Some(&session_id) {
                        self.current = None;
                    }
                    self.emit(Event::Deleted(session_id))
                })
            }
        };
        if let Err(e) = result {
            self.emit(Event::Error(op, e));
        }
    }

    /// The server's identity, then which of `legacy` it holds. Waits (with the usual
    /// retries) for a server that is not up yet; a server without GetLibraryStatus has
    /// no identity.
    async fn identify(&mut self, mut legacy: Vec<pb::SessionRef>) -> Result<(), ViewerError> {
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

    async fn heartbeat(&mut self) {
        let was_down = matches!(
            self.connection,
            Connection::Reconnecting(_) | Connection::Waiting(_) | Connection::Busy(_)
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
                    // Busy with other requests, or said no: it is up.
                    _ => Connection::Connected,
                });
            }
        }
    }

    async fn list_motions(&mut self) -> Result<(), ViewerError> {
        let resp = self
            .call("Listing motions", |mut c| async move {
                c.library
                    .list_motions(pb::ListMotionsRequest::default())
                    .await
            })
            .await?;
        self.emit(Event::Motions(resp.motions));
        Ok(())
    }

    /// One look at the library's preparation; the heartbeat repeats it until the
    /// library is ready. A server without the call is no error.
    async fn library_status(&mut self) -> Result<(), ViewerError> {
        let mut l = self.clients.library.clone();
        match l
            .get_library_status(pb::GetLibraryStatusRequest::default())
            .await
        {
            Ok(resp) => {
                let st = resp.into_inner();
                self.library_status = if st.ready {
                    LibraryPoll::Ready
                } else {
                    LibraryPoll::Wanted
                };
                self.emit(Event::LibraryStatus(Some(st)));
            }
            Err(s) if s.code() == Code::Unimplemented => {
                self.library_status = LibraryPoll::Unimplemented;
                self.emit(Event::LibraryStatus(None));
            }
            // Transient or otherwise: the next heartbeat asks again.
            Err(_) => {}
        }
        Ok(())
    }

    async fn create(&mut self, req: pb::CreateSessionRequest) -> Result<(), ViewerError> {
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

    async fn refresh(&mut self) -> Result<(), ViewerError> {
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

    /// Forwards a stream of chunks to the UI, restarting it when the connection drops.
    async fn forward<F, Fut>(
        &mut self,
        action: &str,
        target: Target,
        mut open: F,
    ) -> Result<(), ViewerError>
    where
        F: FnMut(Clients) -> Fut,
        Fut: Future<Output = Chunks>,
    {
        let start = Instant::now();
        let mut tries = Tries::default();
        loop {
            let clients = self.clients.clone();
            let attempt: Result<(), Status> = async {
                let mut stream = open(clients).await?.into_inner();
                let mut started = None;
                while let Some(chunk) = stream.message().await? {
                    if started.is_none() {
                        if std::env::var_os("IEC_MOTION_VIEWER_TRACE").is_some() {
                            eprintln!("first chunk {:?}", start.elapsed());
                        }
                        started = Some(chunk.generation_id);
                        self.set_connection(Connection::Connected);
                        self.emit(Event::StreamStart(target, chunk.generation_id));
                    }
                    self.emit(Event::Chunk(target, Box::new(chunk)));
                }
                if let Some(g) = started {
                    self.emit(Event::StreamEnd(target, g));
                }
                Ok(())
            }
            .await;
            match attempt {
                Ok(()) => return Ok(()),
                Err(s) => self.back_off(action, &s, start, &mut tries).await?,
            }
        }
    }

    async fn stream_generation(
        &mut self,
        target: Target,
        generation_id: Option<u32>,
    ) -> Result<(), ViewerError> {
        let action = "Streaming the generation";
        let r = self.session_ref(action)?;
        let req = pb::StreamGenerationRequest {
            session_id: r.session_id,
            secret: r.secret,
            generation_id,
            max_frame_rate: STREAM_FRAME_RATE,
            position_encoding: pb::PositionEncoding::Int16 as i32,
            ..Default::default()
        };
        self.forward(action, target, |mut c| {
            let req = req.clone();
            async move { c.sessions.stream_generation(req).await }
        })
        .await
    }

    async fn preview(&mut self, motion_id: String) -> Result<(), ViewerError> {
        let req = pb::StreamMotionRequest {
            motion_id,
            max_frame_rate: STREAM_FRAME_RATE,
            position_encoding: pb::PositionEncoding::Int16 as i32,
            ..Default::default()
        };
        self.forward("Previewing the motion", Target::Preview, |mut c| {
            let req = req.clone();
            async move { c.library.stream_motion(req).await }
        })
        .await
    }

    async fn rate(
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

    async fn branch(&mut self, generation_id: u32) -> Result<(), ViewerError> {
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

    async fn export(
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

    /// Uploads each file in turn (one bad file does not stop the others), then lists the
    /// library again.
    async fn upload(&mut self, paths: Vec<PathBuf>) -> Result<(), ViewerError> {
        for path in paths {
            let file = path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| path.display().to_string());
            let action = format!("Uploading {file}");
            // Never read more than one message may carry (the server's own limit is
            // lower and it says so).
            if let Ok(meta) = std::fs::metadata(&path)
                && meta.len() > MAX_MESSAGE as u64
            {
                self.emit(Event::Error(
                    Op::Upload,
                    ViewerError::local(
                        &action,
                        format!(
                            "{} is {} MiB, more than the {} MiB one upload may be",
                            path.display(),
                            meta.len() >> 20,
                            MAX_MESSAGE >> 20
                        ),
                    ),
                ));
                continue;
            }
            let bvh = match std::fs::read(&path) {
                Ok(b) => b,
                Err(e) => {
                    self.emit(Event::Error(
                        Op::Upload,
                        ViewerError::local(&action, format!("cannot read {}: {e}", path.display())),
                    ));
                    continue;
                }
            };
            let req = pb::UploadMotionRequest {
                name: upload_name(&file),
                bvh,
                ..Default::default()
            };
            match self
                .call(&action, |mut c| {
                    let req = req.clone();
                    async move { c.library.upload_motion(req).await }
                })
                .await
            {
                Ok(info) => self.emit(Event::Uploaded(Box::new(info))),
                Err(e) => self.emit(Event::Error(Op::Upload, e)),
            }
        }
        self.library_status = LibraryPoll::Wanted;
        self.list_motions().await
    }

    async fn remove_motion(&mut self, motion_id: String) -> Result<(), ViewerError> {
        let req = pb::RemoveMotionRequest {
            motion_id: motion_id.clone(),
            ..Default::default()
        };
        self.call("Removing the motion", |mut c| {
            let req = req.clone();
            async move { c.library.remove_motion(req).await }
        })
        .await?;
        self.emit(Event::Removed(motion_id));
        self.list_motions().await
    }
}

/// `s` with every character outside ASCII letters, digits, `-`, `_` and `.` replaced by
/// `_`: the letters both an upload's name and a saved file's name may use, so neither can
/// carry a path separator, a control character or a shell-hostile byte.
fn filename_chars(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The name an upload goes by: the file's stem in the letters the server accepts.
pub fn upload_name(file: &str) -> String {
    let stem = file
        .rsplit_once('.')
        .filter(|(s, ext)| !s.is_empty() && ext.eq_ignore_ascii_case("bvh"))
        .map(|(s, _)| s)
        .unwrap_or(file);
    let name = filename_chars(stem);
    let name = name.trim_matches('.').to_string();
    if name.is_empty() {
        "upload".into()
    } else {
        name
    }
}

/// The server's suggested name, reduced to one harmless path component.
pub fn safe_filename(suggested: &str, generation_id: u32, candidate_index: u32) -> String {
    let base = suggested.rsplit(['/', '\\']).next().unwrap_or("");
    let cleaned = filename_chars(base);
    let cleaned = cleaned.trim_start_matches('.').to_string();
    if cleaned.is_empty() {
        format!("generation{generation_id}_candidate{candidate_index}.bvh")
    } else if cleaned.to_ascii_lowercase().ends_with(".bvh") {
        cleaned
    } else {
        format!("{cleaned}.bvh")
    }
}

/// A fresh id for one Rate (128 random bits from the OS-seeded hasher, no extra crate).
pub fn request_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let mut out = String::with_capacity(32);
    for _ in 0..2 {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u128(
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0),
        );
        out.push_str(&format!("{:016x}", h.finish()));
    }
    out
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
    fn upload_names_are_what_the_server_accepts() {
        assert_eq!(upload_name("my walk.bvh"), "my_walk");
        assert_eq!(upload_name("run.BVH"), "run");
        assert_eq!(upload_name(".bvh"), "bvh");
        assert_eq!(upload_name("ü.bvh"), "_");
    }

    #[test]
    fn request_ids_differ() {
        let (a, b) = (request_id(), request_id());
        assert_eq!(a.len(), 32);
        assert_ne!(a, b);
    }

    #[test]
    fn tls_needs_both_halves_of_a_client_identity() {
        let dir = std::env::temp_dir();
        let ca = dir.join(format!("iec-viewer-ca-{}.pem", std::process::id()));
        std::fs::write(&ca, "not a certificate").unwrap();
        let cfg = |cert: Option<PathBuf>, key: Option<PathBuf>| Config {
            server: "http://127.0.0.1:1".into(),
            token: None,
            tls: Some(Tls {
                ca: ca.clone(),
                cert,
                key,
            }),
            give_up_after: None,
        };
        let e = endpoint(&cfg(Some(ca.clone()), None)).unwrap_err();
        assert!(e.contains("together"), "{e}");
        let mut missing = cfg(None, None);
        missing.tls.as_mut().unwrap().ca = dir.join("no-such-ca.pem");
        assert!(endpoint(&missing).unwrap_err().contains("--tls-ca"));
        std::fs::remove_file(&ca).unwrap();
    }
}
