//! What every child process of a run does about its parent: the kernel sends it
//! SIGTERM when the orchestrator dies (`PR_SET_PDEATHSIG`), and it checks the
//! parent in every wait, so an orphan never lingers.

/// Why a child's loop ended without an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Leave {
    /// The orchestrator said stop.
    Stop,
    /// SIGINT/SIGTERM.
    Signal,
    /// The orchestrator is gone.
    Orphaned,
    /// The run's shared memory is gone (deleted by someone else).
    RunGone,
    /// The supervisor is dead and nobody said so: no plan is possible.
    SupervisorGone,
}

impl Leave {
    /// The child's exit code: 0 when it was told to leave (a stop, a signal, no
    /// parent), else a code the orchestrator names ([`Leave::of_exit_code`]);
    /// an error exits 1.
    pub fn exit_code(self) -> u8 {
        match self {
            Self::Stop | Self::Signal | Self::Orphaned => 0,
            Self::RunGone => 3,
            Self::SupervisorGone => 4,
        }
    }

    /// The way of leaving a child's exit code says, when it says one.
    pub fn of_exit_code(code: i32) -> Option<Self> {
        match code {
            3 => Some(Self::RunGone),
            4 => Some(Self::SupervisorGone),
            _ => None,
        }
    }

    /// What the child found, in words.
    pub fn reason(self) -> &'static str {
        match self {
            Self::Stop => "told to stop",
            Self::Signal => "signalled",
            Self::Orphaned => "its orchestrator is gone",
            Self::RunGone => "the run's shared memory is gone",
            Self::SupervisorGone => "the supervisor is dead",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ParentError {
    #[error("prctl(PR_SET_PDEATHSIG) failed")]
    DeathSignal,
    #[error("the orchestrator (pid {0}) is already gone")]
    Gone(u32),
}

/// Asks the kernel to send SIGTERM when the parent dies, then checks the parent
/// did not die before that (the race of `PR_SET_PDEATHSIG`).
pub fn follow_parent(parent_pid: u32) -> Result<(), ParentError> {
    // SAFETY: prctl with PR_SET_PDEATHSIG takes a signal number and no pointers.
    let r = unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong) };
    if r != 0 {
        return Err(ParentError::DeathSignal);
    }
    if !parent_alive(parent_pid) {
        return Err(ParentError::Gone(parent_pid));
    }
    Ok(())
}

/// Whether the process that started this one is still its parent.
pub fn parent_alive(parent_pid: u32) -> bool {
    // SAFETY: getppid has no preconditions.
    (unsafe { libc::getppid() }) as u32 == parent_pid
}

/// Whether process `pid` runs: it exists (`kill(pid, 0)`) and has not exited
/// (a zombie, dead but not yet reaped by its parent, reads `Z` in
/// `/proc/PID/stat`). One syscall and one small read: cheap enough for every
/// agent to ask about the supervisor once a second, where iceoryx2's node
/// list reads and parses every node's file (O(N) per agent, O(N^2) per
/// second for the fleet).
pub fn alive(pid: u32) -> bool {
    let Ok(p) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: signal 0 only checks that the process exists; nothing is sent.
    if p <= 0 || unsafe { libc::kill(p, 0) } != 0 {
        return false;
    }
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state follows the command name, which is in parentheses.
        Ok(stat) => stat
            .rsplit_once(')')
            .is_none_or(|(_, rest)| !rest.trim_start().starts_with(['Z', 'X'])),
        Err(_) => true,
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)`: every page of this process, now and
/// later, stays in RAM (`runtime.lock_memory`). Fails when the OS refuses
/// (RLIMIT_MEMLOCK without CAP_IPC_LOCK).
pub fn lock_memory() -> std::io::Result<()> {
    // SAFETY: mlockall takes flags only and touches no memory of ours.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zombie_and_a_reaped_child_are_not_alive() {
        assert!(alive(std::process::id()));
        let mut c = std::process::Command::new("true")
            .spawn()
            .expect("spawn true");
        let pid = c.id();
        // Exited, not yet reaped: a zombie.
        std::thread::sleep(std::time::Duration::from_millis(200));
        assert!(!alive(pid), "a zombie is dead");
        let _ = c.wait();
        assert!(!alive(pid), "a reaped child is gone");
        assert!(!alive(0));
    }
}
