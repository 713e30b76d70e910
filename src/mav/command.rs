//! COMMAND_LONG with COMMAND_ACK handling (<https://mavlink.io/en/services/command.html>):
//! resend with an incremented `confirmation` after each ack timeout, keep waiting while the
//! autopilot answers MAV_RESULT_IN_PROGRESS, and map every other result to a typed outcome.

use std::time::Duration;

use super::dialect::{MavCmd, MavResult};
use super::link::{Link, LinkError};
use super::{CommandSpec, MavMessage};

/// Timeouts and retries of COMMAND_LONG.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandConfig {
    /// How long to wait for the ack of one attempt (default 0.5 s, as MAVSDK).
    pub ack_timeout: Duration,
    /// Attempts in all, the first included (default 3).
    pub attempts: u32,
    /// Longest total wait while the autopilot reports IN_PROGRESS (default 10 s).
    pub in_progress_limit: Duration,
}

impl Default for CommandConfig {
    fn default() -> Self {
        Self {
            ack_timeout: Duration::from_millis(500),
            attempts: 3,
            in_progress_limit: Duration::from_secs(10),
        }
    }
}

/// Why a command did not succeed. Every refusal keeps the command it refers to.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CommandError {
    /// MAV_RESULT_DENIED: understood, but refused (preconditions not met).
    #[error("{0:?} denied")]
    Denied(MavCmd),
    /// MAV_RESULT_TEMPORARILY_REJECTED: refused now, may work later.
    #[error("{0:?} temporarily rejected")]
    TemporarilyRejected(MavCmd),
    /// MAV_RESULT_UNSUPPORTED: the autopilot does not know the command or its parameters.
    #[error("{0:?} unsupported")]
    Unsupported(MavCmd),
    /// MAV_RESULT_FAILED: accepted but failed.
    #[error("{0:?} failed")]
    Failed(MavCmd),
    /// MAV_RESULT_CANCELLED.
    #[error("{0:?} cancelled")]
    Cancelled(MavCmd),
    /// Any other result code.
    #[error("{0:?} answered {1:?}")]
    Other(MavCmd, MavResult),
    /// No ack after every attempt.
    #[error("{command:?}: no COMMAND_ACK after {attempts} attempts")]
    TimedOut {
        /// The command.
        command: MavCmd,
        /// Attempts made.
        attempts: u32,
    },
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

impl CommandError {
    /// True when the autopilot answered and refused (denied, rejected, unsupported, failed).
    pub fn is_refusal(&self) -> bool {
        !matches!(self, Self::TimedOut { .. } | Self::Link(_))
    }
}

/// Map an ack result to the outcome.
pub fn ack_result(command: MavCmd, r: MavResult) -> Result<(), CommandError> {
    match r {
        MavResult::MAV_RESULT_ACCEPTED => Ok(()),
        MavResult::MAV_RESULT_DENIED => Err(CommandError::Denied(command)),
        MavResult::MAV_RESULT_TEMPORARILY_REJECTED => {
            Err(CommandError::TemporarilyRejected(command))
        }
        MavResult::MAV_RESULT_UNSUPPORTED => Err(CommandError::Unsupported(command)),
        MavResult::MAV_RESULT_FAILED => Err(CommandError::Failed(command)),
        MavResult::MAV_RESULT_CANCELLED => Err(CommandError::Cancelled(command)),
        r => Err(CommandError::Other(command, r)),
    }
}

/// Send `spec` to `target` (system, component) and wait for its ack.
pub async fn command_long(
    link: &Link,
    target: (u8, u8),
    spec: CommandSpec,
    cfg: &CommandConfig,
) -> Result<(), CommandError> {
    let mut sub = link.subscribe(); // before sending, so the ack cannot slip past
    let mut in_progress = Duration::ZERO;
    let mut attempt = 0u32;
    while attempt < cfg.attempts.max(1) {
        link.send(spec.command_long(target, attempt.min(255) as u8))
            .await?;
        attempt += 1;
        loop {
            let got = sub
                .recv_map(cfg.ack_timeout, |r| match &r.frame.msg {
                    MavMessage::COMMAND_ACK(a)
                        if a.command == spec.command
                            && r.frame.header.system_id == target.0 as u32 =>
                    {
                        Some(a.result)
                    }
                    _ => None,
                })
                .await;
            match got {
                Ok(MavResult::MAV_RESULT_IN_PROGRESS) => {
                    in_progress += cfg.ack_timeout;
                    if in_progress > cfg.in_progress_limit {
                        return Err(CommandError::TimedOut {
                            command: spec.command,
                            attempts: attempt,
                        });
                    }
                }
                Ok(r) => return ack_result(spec.command, r),
                Err(LinkError::Timeout(_)) => break,
                Err(e) => return Err(e.into()),
            }
        }
        tracing::debug!("{:?}: no ack, attempt {attempt}", spec.command);
    }
    Err(CommandError::TimedOut {
        command: spec.command,
        attempts: attempt,
    })
}
