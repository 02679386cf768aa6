//! The processes around the cores: [`agent`] drives one `agent::AgentCore`,
//! [`supervisor`] drives `supervisor::Supervisor`, each as a protocol over a
//! link: the iceoryx2 one built on the wire's node runtime (`wire::node`) in
//! the real processes, a scripted one in the protocols' unit tests. The
//! binaries `agent` and `supervisor` are thin `main`s over [`agent::run`] and
//! [`supervisor::run`]; the orchestrator's hidden subcommands call the same
//! functions. [`budget`] is the wall-clock budget both engines give a step,
//! [`settings`] the solver configuration as it travels.

pub mod agent;
pub mod budget;
pub mod receive;
pub mod settings;
pub mod supervisor;
#[cfg(test)]
mod testkit;

/// The command line every child of a run gets from the orchestrator.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The run's shared-memory prefix (ends in `_`).
    #[arg(long)]
    pub prefix: String,
    /// The run's iceoryx2 root directory.
    #[arg(long)]
    pub root: std::path::PathBuf,
    /// Fleet size (sizes the services).
    #[arg(long)]
    pub agents: usize,
    /// The orchestrator's pid: the process leaves when it is gone.
    #[arg(long)]
    pub parent_pid: u32,
    /// `mlockall` before anything else (`runtime.lock_memory`).
    #[arg(long)]
    pub lock_memory: bool,
}

impl RunArgs {
    /// Locks this process's memory when asked; the error names the setting.
    pub fn lock_memory_if_asked(&self) -> anyhow::Result<()> {
        if self.lock_memory {
            wire::process::lock_memory().map_err(|e| {
                anyhow::anyhow!(
                    "runtime.lock_memory: the OS refused mlockall ({e}): it needs \
                     CAP_IPC_LOCK or a large enough RLIMIT_MEMLOCK (ulimit -l)"
                )
            })?;
        }
        Ok(())
    }
}
