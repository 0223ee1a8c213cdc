//! Real-time scheduling of the loop's threads on a robot PC (`[realtime]` of the run file):
//! the I/O thread (SYNC, drive frames) and the controller thread under `SCHED_FIFO`, and the
//! process's memory locked (`mlockall`) so that no page fault stalls a cycle. Off by default.
//!
//! Each setting needs a permission: `SCHED_FIFO` needs root, `CAP_SYS_NICE` or an `rtprio` limit
//! at least the priority (`ulimit -r`; `@realtime - rtprio 90` in
//! `/etc/security/limits.conf`), the memory lock `CAP_IPC_LOCK` or a `memlock` limit above the
//! process's size (`ulimit -l`). A setting the process may not apply is a warning that says
//! which permission is missing, and the run goes on with normal scheduling; with
//! `required = true` it refuses to start instead (before anything is enabled). What was applied
//! is read back from the kernel, not assumed.

use serde::{Deserialize, Serialize};
use thread_priority::{
    RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
    set_thread_priority_and_policy, thread_native_id, thread_schedule_policy_param,
};

/// `[realtime]`: scheduling of the loop's threads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Run the I/O and controller threads under `SCHED_FIFO` (and lock memory if
    /// `lock_memory`). Default false.
    pub enabled: bool,
    /// `SCHED_FIFO` priority of the I/O thread, 1..=99, above the controller's. Default 80.
    pub io_priority: u8,
    /// `SCHED_FIFO` priority of the controller thread, 1..=99. Default 70.
    pub control_priority: u8,
    /// Lock the process's current and future memory (`mlockall`). Default true.
    pub lock_memory: bool,
    /// Refuse to start when a setting cannot be applied, instead of a warning. Default false.
    pub required: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        RealtimeConfig {
            enabled: false,
            io_priority: 80,
            control_priority: 70,
            lock_memory: true,
            required: false,
        }
    }
}

impl RealtimeConfig {
    /// Checks the priorities.
    ///
    /// # Errors
    /// A priority outside 1..=99, or the I/O thread's not above the controller's (the I/O
    /// thread must preempt the controller's solve to send the SYNC on time).
    pub fn validate(&self) -> anyhow::Result<()> {
        for (field, p) in [
            ("realtime.io_priority", self.io_priority),
            ("realtime.control_priority", self.control_priority),
        ] {
            if !(1..=99).contains(&p) {
                anyhow::bail!("{field} = {p}: must be a SCHED_FIFO priority in 1..=99");
            }
        }
        if self.io_priority <= self.control_priority {
            anyhow::bail!(
                "realtime.io_priority = {} must be above realtime.control_priority = {} (the I/O \
                 thread preempts the controller's solve to send each SYNC on time)",
                self.io_priority,
                self.control_priority
            );
        }
        Ok(())
    }
}

/// What the permission error means, and how to grant it.
fn permission_hint(errno: i32) -> &'static str {
    match rustix::io::Errno::from_raw_os_error(errno) {
        rustix::io::Errno::PERM => {
            "not permitted (EPERM): run as root, grant CAP_SYS_NICE, or raise the rtprio limit \
             (ulimit -r; e.g. '@realtime - rtprio 90' in /etc/security/limits.conf)"
        }
        rustix::io::Errno::INVAL => {
            "invalid (EINVAL): the priority is outside what this kernel allows"
        }
        _ => "refused by the kernel",
    }
}

/// Puts the calling thread under `SCHED_FIFO` at `priority` and reads the policy back.
///
/// # Errors
/// What the kernel refused, with the permission to grant (module docs), or a read-back that
/// does not show the policy.
pub fn fifo_current_thread(priority: u8) -> Result<(), String> {
    let prio = ThreadPriority::try_from(priority)
        .map_err(|e| format!("SCHED_FIFO priority {priority}: {e}"))?;
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    set_thread_priority_and_policy(thread_native_id(), prio, policy).map_err(|e| match e {
        thread_priority::Error::OS(errno) => {
            format!("SCHED_FIFO priority {priority}: {}", permission_hint(errno))
        }
        other => format!("SCHED_FIFO priority {priority}: {other:?}"),
    })?;
    match thread_schedule_policy_param(thread_native_id()) {
        Ok((p, params)) if p == policy && params.sched_priority == i32::from(priority) => Ok(()),
        Ok((p, params)) => Err(format!(
            "SCHED_FIFO priority {priority} was accepted but the thread reads back {p:?} at \
             priority {}",
            params.sched_priority
        )),
        Err(e) => Err(format!("reading the thread's scheduling back: {e:?}")),
    }
}

/// Back to normal scheduling (`SCHED_OTHER`) for the calling thread.
#[cfg(test)]
fn normal_current_thread() -> Result<(), String> {
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(0u8.try_into()?),
        ThreadSchedulePolicy::Normal(thread_priority::NormalThreadSchedulePolicy::Other),
    )
    .map_err(|e| format!("SCHED_OTHER: {e:?}"))
}

/// Locks the process's current and future pages in memory.
///
/// # Errors
/// What the kernel refused, with the permission to grant.
pub fn lock_memory() -> Result<(), String> {
    use rustix::mm::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE).map_err(|e| {
        let hint = match e {
            rustix::io::Errno::PERM => "not permitted (EPERM): grant CAP_IPC_LOCK or run as root",
            rustix::io::Errno::NOMEM => {
                "over the memlock limit (ENOMEM): raise it (ulimit -l; 'memlock' in \
                 /etc/security/limits.conf) above the process's size"
            }
            _ => "refused by the kernel",
        };
        format!("locking memory (mlockall): {hint} ({e})")
    })
}

/// Start-up, before anything is opened or enabled: the memory lock, and whether the kernel
/// grants `SCHED_FIFO` at the I/O thread's priority (tried on a short-lived thread of its own:
/// threads inherit their creator's policy, so the loop's threads take theirs only when they
/// start, [`fifo_current_thread`]). Logs each result. Returns whether `SCHED_FIFO` may be used.
///
/// # Errors
/// With `required`, the first setting that could not be applied.
pub fn apply_at_start(cfg: &RealtimeConfig) -> anyhow::Result<bool> {
    if !cfg.enabled {
        return Ok(false);
    }
    let io_priority = cfg.io_priority;
    let fifo = std::thread::spawn(move || fifo_current_thread(io_priority))
        .join()
        .unwrap_or_else(|_| Err("the SCHED_FIFO probe thread panicked".to_owned()));
    let mut results = vec![fifo.clone().map(|()| {
        format!(
            "SCHED_FIFO permitted (I/O thread {}, controller thread {})",
            cfg.io_priority, cfg.control_priority
        )
    })];
    if cfg.lock_memory {
        results.push(lock_memory().map(|()| "memory locked (mlockall)".to_owned()));
    }
    for r in results {
        match r {
            Ok(done) => tracing::info!("real-time: {done}"),
            Err(why) if cfg.required => {
                anyhow::bail!("[realtime] required = true, but {why}")
            }
            Err(why) => tracing::warn!("real-time: {why}; running without it"),
        }
    }
    Ok(fifo.is_ok())
}

/// A loop thread's start: `SCHED_FIFO` at `priority` when `permitted`, with a warning naming
/// the thread if the kernel refuses after all.
pub fn enter(thread: &str, permitted: bool, priority: u8) {
    if !permitted {
        return;
    }
    match fifo_current_thread(priority) {
        Ok(()) => tracing::info!("real-time: {thread} thread under SCHED_FIFO priority {priority}"),
        Err(why) => tracing::warn!("real-time: {thread} thread: {why}; normal scheduling"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn priorities_are_checked() {
        assert!(RealtimeConfig::default().validate().is_ok());
        let bad = RealtimeConfig {
            io_priority: 0,
            ..RealtimeConfig::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("realtime.io_priority = 0")
        );
        let inverted = RealtimeConfig {
            io_priority: 50,
            control_priority: 60,
            ..RealtimeConfig::default()
        };
        let e = inverted.validate().unwrap_err().to_string();
        assert!(e.contains("must be above"), "{e}");
        assert!(!apply_at_start(&RealtimeConfig::default()).unwrap());
    }

    /// On a thread of its own: either the kernel grants SCHED_FIFO and it reads back, or the
    /// refusal says which permission is missing.
    #[test]
    fn fifo_is_applied_and_read_back_or_the_refusal_names_the_permission() {
        std::thread::spawn(|| match fifo_current_thread(10) {
            Ok(()) => {
                let (p, params) = thread_schedule_policy_param(thread_native_id()).unwrap();
                assert_eq!(
                    p,
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo)
                );
                assert_eq!(params.sched_priority, 10);
                normal_current_thread().unwrap();
                let (p, _) = thread_schedule_policy_param(thread_native_id()).unwrap();
                assert!(matches!(p, ThreadSchedulePolicy::Normal(_)));
            }
            Err(why) => assert!(
                why.contains("CAP_SYS_NICE") || why.contains("EINVAL"),
                "{why}"
            ),
        })
        .join()
        .unwrap();
    }
}
