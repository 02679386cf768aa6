//! Where and how the fleet's processes run, as on the vehicles they emulate:
//! which cores each may use (`runtime.cpu_affinity`) and the realtime scheduler
//! (`runtime.realtime_priority`, `runtime.realtime_policy`). A child gets its
//! cores and its scheduler between fork and exec (so it never runs a moment
//! without them); the orchestrator pins itself. [`Placement::probe`] asks the
//! OS once, before anything of the run exists, so a refusal is a clear error
//! and nothing is left behind. `runtime.lock_memory` travels to the children as
//! `--lock-memory` (`mlockall` must be called by the process itself).

use std::path::PathBuf;
use std::process::{Command, Stdio};

use wire::node::Role;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    Fifo,
    RoundRobin,
}

impl Policy {
    fn raw(self) -> libc::c_int {
        match self {
            Policy::Fifo => libc::SCHED_FIFO,
            Policy::RoundRobin => libc::SCHED_RR,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Policy::Fifo => "SCHED_FIFO",
            Policy::RoundRobin => "SCHED_RR",
        }
    }
}

/// The validated `[runtime]` placement of a run (default: none of it).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Placement {
    pub orchestrator: Option<Vec<usize>>,
    pub supervisor: Option<Vec<usize>>,
    pub agents: Option<Vec<usize>>,
    /// Agent `Ai` on core `agents[(i - 1) % len]` (else on all of `agents`).
    pub spread: bool,
    /// The children's scheduler and priority.
    pub realtime: Option<(Policy, i32)>,
    pub lock_memory: bool,
}

impl Placement {
    pub fn is_default(&self) -> bool {
        *self
            == Placement {
                spread: self.spread,
                ..Placement::default()
            }
    }

    /// The cores `role` may use (`None`: any).
    pub fn cores_of(&self, role: Role) -> Option<Vec<usize>> {
        match role {
            Role::Orchestrator => self.orchestrator.clone(),
            Role::Supervisor => self.supervisor.clone(),
            Role::Agent(a) => self.agents.as_ref().map(|v| match self.spread {
                true => vec![v[a.index() % v.len()]],
                false => v.clone(),
            }),
        }
    }

    /// What a child in `role` is given between fork and exec. The supervisor
    /// runs one priority above the agents: every agent waits for its batch,
    /// and an agent's step under SCHED_FIFO would otherwise hold its core until
    /// the step ends (measured: docs/performance.md, "Pinning and priorities").
    pub fn child(&self, role: Role) -> ChildSched {
        let above = matches!(role, Role::Supervisor) as i32;
        ChildSched {
            cpus: self.cores_of(role).map(|c| cpu_set(&c)),
            sched: self
                .realtime
                .map(|(p, prio)| (p.raw(), (prio + above).min(99))),
        }
    }

    /// One line for the summary and the human report ("" when default).
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if let Some(c) = &self.orchestrator {
            parts.push(format!("orchestrator on cores {}", list(c)));
        }
        if let Some(c) = &self.supervisor {
            parts.push(format!("supervisor on cores {}", list(c)));
        }
        if let Some(c) = &self.agents {
            parts.push(match self.spread {
                true => format!("agents round-robin over cores {}", list(c)),
                false => format!("agents on cores {}", list(c)),
            });
        }
        if let Some((p, prio)) = self.realtime {
            let sup = (prio + 1).min(99);
            parts.push(format!("{} priority {prio} (supervisor {sup})", p.name()));
        }
        if self.lock_memory {
            parts.push("memory locked".into());
        }
        parts.join("; ")
    }

    /// Pins this process (the orchestrator) when asked.
    pub fn pin_orchestrator(&self) -> Result<(), String> {
        let Some(c) = &self.orchestrator else {
            return Ok(());
        };
        let set = cpu_set(c);
        // SAFETY: `set` is a valid cpu_set_t of the size passed.
        let r = unsafe { libc::sched_setaffinity(0, std::mem::size_of_val(&set), &set) };
        if r == 0 {
            Ok(())
        } else {
            Err(format!(
                "runtime.cpu_affinity.orchestrator: the OS refused cores {} ({})",
                list(c),
                std::io::Error::last_os_error()
            ))
        }
    }

    /// Starts `program --help` placed as agent A1 and as the supervisor: a
    /// refusal of the OS (cores, scheduler, priority) comes out here, with
    /// the setting named, before the run has created or spawned anything.
    pub fn probe(&self, program: &(PathBuf, Vec<String>)) -> Result<(), String> {
        if self.is_default() {
            return Ok(());
        }
        for role in [Role::Supervisor, Role::Agent(shared_types::AgentId(0))] {
            let mut c = Command::new(&program.0);
            c.args(&program.1)
                .arg("--help")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null());
            self.child(role).install(&mut c);
            let status = c.spawn().and_then(|mut ch| ch.wait());
            if let Err(e) = status {
                return Err(self.refusal(role, &e));
            }
        }
        Ok(())
    }

    /// The error for an OS refusal of this placement for `role`.
    pub fn refusal(&self, role: Role, e: &std::io::Error) -> String {
        let who = role.node_name();
        match (e.raw_os_error(), self.realtime) {
            (Some(libc::EPERM), Some((p, prio))) => format!(
                "runtime.realtime_priority: the OS refused {} priority {prio} for {who} ({e}): \
                 it needs CAP_SYS_NICE (run as root, or setcap cap_sys_nice+ep on the \
                 binaries) or an RLIMIT_RTPRIO of at least {prio} (ulimit -r; rtprio in \
                 /etc/security/limits.conf)",
                p.name()
            ),
            _ => format!(
                "runtime.cpu_affinity / runtime.realtime_priority: the OS refused the \
                 placement of {who} ({}) ({e})",
                self.describe()
            ),
        }
    }
}

/// A child's cores and scheduler, applied between fork and exec.
#[derive(Clone, Copy)]
pub struct ChildSched {
    cpus: Option<libc::cpu_set_t>,
    sched: Option<(libc::c_int, libc::c_int)>,
}

impl ChildSched {
    /// Makes `c` apply this placement in the child before exec; a refusal
    /// fails the spawn with the OS's error.
    pub fn install(self, c: &mut Command) {
        if self.cpus.is_none() && self.sched.is_none() {
            return;
        }
        use std::os::unix::process::CommandExt;
        // SAFETY: the closure only makes two system calls on values it owns
        // (no allocation, no lock), which is what is allowed between fork and
        // exec.
        unsafe {
            c.pre_exec(move || self.apply());
        }
    }

    fn apply(&self) -> std::io::Result<()> {
        if let Some(set) = &self.cpus {
            // SAFETY: `set` is a valid cpu_set_t of the size passed.
            if unsafe { libc::sched_setaffinity(0, std::mem::size_of_val(set), set) } != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
        if let Some((policy, prio)) = self.sched {
            let param = libc::sched_param {
                sched_priority: prio,
            };
            // SAFETY: `param` is a valid sched_param.
            if unsafe { libc::sched_setscheduler(0, policy, &param) } != 0 {
                return Err(std::io::Error::last_os_error());
            }
        }
        Ok(())
    }
}

fn cpu_set(cores: &[usize]) -> libc::cpu_set_t {
    // SAFETY: cpu_set_t is a plain bit array; all zeros is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    for &c in cores {
        // SAFETY: CPU_SET bounds-checks `c` against the set's size.
        unsafe { libc::CPU_SET(c, &mut set) };
    }
    set
}

/// The cores this process may use (`sched_getaffinity`, as `nproc` counts).
pub fn available_cores() -> Vec<usize> {
    // SAFETY: as in `cpu_set`.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `set` is a valid, writable cpu_set_t of the size passed.
    let r = unsafe { libc::sched_getaffinity(0, std::mem::size_of_val(&set), &mut set) };
    if r != 0 {
        return (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect();
    }
    let max = 8 * std::mem::size_of_val(&set);
    // SAFETY: `c` is below the set's size in bits.
    (0..max)
        .filter(|&c| unsafe { libc::CPU_ISSET(c, &set) })
        .collect()
}

/// `0-3`, `0, 2, 5`: a core list as `taskset -c` reads it.
pub fn list(cores: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cores.len() {
        let mut j = i;
        while j + 1 < cores.len() && cores[j + 1] == cores[j] + 1 {
            j += 1;
        }
        out.push(match j - i {
            0 => cores[i].to_string(),
            1 => format!("{},{}", cores[i], cores[j]),
            _ => format!("{}-{}", cores[i], cores[j]),
        });
        i = j + 1;
    }
    out.join(",")
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::AgentId;

    #[test]
    fn core_lists_read_like_taskset() {
        assert_eq!(list(&[0, 1, 2, 3]), "0-3");
        assert_eq!(list(&[0, 2, 5, 6]), "0,2,5,6");
        assert_eq!(list(&[0, 1, 3, 4, 5]), "0,1,3-5");
        assert_eq!(list(&[]), "");
    }

    #[test]
    fn agents_spread_round_robin() {
        let p = Placement {
            agents: Some(vec![2, 3]),
            spread: true,
            ..Placement::default()
        };
        let of = |i| p.cores_of(Role::Agent(AgentId(i)));
        assert_eq!(
            (of(0), of(1), of(2)),
            (Some(vec![2]), Some(vec![3]), Some(vec![2]))
        );
        assert_eq!(p.cores_of(Role::Supervisor), None);
        let all = Placement {
            spread: false,
            ..p.clone()
        };
        assert_eq!(all.cores_of(Role::Agent(AgentId(5))), Some(vec![2, 3]));
        assert!(Placement::default().is_default());
        assert!(!p.is_default());
    }

    #[test]
    fn this_process_has_a_core() {
        assert!(!available_cores().is_empty());
    }
}
