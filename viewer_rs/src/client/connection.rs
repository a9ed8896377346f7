//! Reaching the server: its address, TLS and token (`Config`), and `spawn`, which starts
//! the network thread: one lazily (re)connecting channel, the session's queue, and the
//! library's queue beside it.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc;
use std::time::Duration;

use tokio::sync::mpsc as tmpsc;
use tonic::Status;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

use super::messages::{Command, Connection, Event, Op};
use super::worker::{LibraryPoll, Worker};
use crate::error::ViewerError;
use crate::pb::library_service_client::LibraryServiceClient;
use crate::pb::session_service_client::SessionServiceClient;

/// Long motions come in chunks, but a whole BVH export is one message.
pub(super) const MAX_MESSAGE: usize = 256 * 1024 * 1024;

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
pub(super) struct Auth(Option<MetadataValue<Ascii>>);

impl tonic::service::Interceptor for Auth {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

pub(super) type Svc = InterceptedService<Channel, Auth>;

/// Both services over one channel; cheap to clone for each try.
#[derive(Clone)]
pub(super) struct Clients {
    pub(super) sessions: SessionServiceClient<Svc>,
    pub(super) library: LibraryServiceClient<Svc>,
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

#[cfg(test)]
mod tests {
    use super::*;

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
