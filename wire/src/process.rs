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
