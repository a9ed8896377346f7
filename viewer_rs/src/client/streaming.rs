//! Streams of motion chunks: a generation's candidates, the best candidate and a library
//! preview, each forwarded to the UI chunk by chunk and restarted when cut off.

use std::future::Future;
use std::time::Instant;

use tonic::{Status, Streaming};

use super::connection::Clients;
use super::messages::{Connection, Event, Target};
use super::retry::Tries;
use super::worker::Worker;
use crate::error::ViewerError;
use crate::pb;

/// Frames a second asked of the server. The grid draws each pose interpolated between
/// the two frames around the playback time (model::Candidate::pose_at), so 60 frames a
/// second look the same as a 120 fps capture at any refresh rate, for half the bytes and
/// half the server's work. Positions come as int16 (within 0.08 mm over a 10 m motion):
/// half the bytes again, far below a pixel.
const STREAM_FRAME_RATE: f64 = 60.0;

type Chunks = Result<tonic::Response<Streaming<pb::MotionChunk>>, Status>;

impl Worker {
    /// Forwards a stream of chunks to the UI, restarting it when the connection drops.
    pub(super) async fn forward<F, Fut>(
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

    pub(super) async fn stream_generation(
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

    pub(super) async fn preview(&mut self, motion_id: String) -> Result<(), ViewerError> {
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
}
