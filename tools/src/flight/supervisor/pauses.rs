//! Cooperative pauses (the bench's slices): tell the pause link's holder that the plant
//! paused, and resume the plant when the holder says so (or has gone).

use runtime::protocol::{ControlRequest, RequestKind};

use super::Supervisor;

impl Supervisor<'_> {
    /// The pause link's holder said to resume (a byte per resume): the plant goes on. False
    /// once the holder has gone; then every pause from now on is resumed at once, so that no
    /// flight waits for a holder that is no more.
    pub(super) fn resumes(&mut self) -> bool {
        use std::io::Read;
        let plan = self.plan;
        let Some(pauses) = &plan.pauses else { return false };
        let mut bytes = [0u8; 64];
        loop {
            match pauses.link().read(&mut bytes) {
                Ok(0) => {
                    self.send(ControlRequest::new(RequestKind::Resume, 0));
                    return false;
                }
                Ok(_) => self.send(ControlRequest::new(RequestKind::Resume, 0)),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return true,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(_) => {
                    self.send(ControlRequest::new(RequestKind::Resume, 0));
                    return false;
                }
            }
        }
    }

    /// The plant paused before `tick`: tell the pause link's holder, or, if it has gone, resume.
    pub(super) fn paused(&mut self, tick: u64) {
        use std::io::Write;
        let plan = self.plan;
        let Some(pauses) = &plan.pauses else { return };
        let told = self.pause_token.is_some() && pauses.link().write_all(&tick.to_le_bytes()).is_ok();
        if !told {
            self.send(ControlRequest::new(RequestKind::Resume, 0));
        }
    }
}
