//! The library service's calls: the motion list, the preparation's progress, uploads
//! and their removal (previews stream: `streaming`).

use std::path::PathBuf;

use tonic::Code;

use super::connection::MAX_MESSAGE;
use super::messages::{Event, Op};
use super::names::upload_name;
use super::worker::{LibraryPoll, Worker};
use crate::error::ViewerError;
use crate::pb;

impl Worker {
    pub(super) async fn list_motions(&mut self) -> Result<(), ViewerError> {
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
    pub(super) async fn library_status(&mut self) -> Result<(), ViewerError> {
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

    /// Uploads each file in turn (one bad file does not stop the others), then lists the
    /// library again.
    pub(super) async fn upload(&mut self, paths: Vec<PathBuf>) -> Result<(), ViewerError> {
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

    pub(super) async fn remove_motion(&mut self, motion_id: String) -> Result<(), ViewerError> {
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
