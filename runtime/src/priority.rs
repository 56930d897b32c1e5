//! Priority classes (see ARCHITECTURE.md, real-time rules): `realtime` — SCHED_FIFO for the control path and the drivers,
//! where the OS permits it; `normal`; `background` — SCHED_IDLE for the trainer, nice 19 where
//! SCHED_IDLE is refused. Applied per thread, so a process can run its control loop at SCHED_FIFO
//! while libtorch's worker threads stay at normal priority and cannot starve the machine. A class
//! that cannot be had falls back and says so: the caller logs the `Outcome`, nothing fails.

use std::io;

use nix::sys::resource::{Resource, getrlimit};

/// What a process or thread asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PriorityClass {
    /// SCHED_FIFO (inference's control thread, the drivers).
    Realtime,
    /// The default time-sharing policy.
    #[default]
    Normal,
    /// SCHED_IDLE, else nice 19 (the trainer): runs only on otherwise idle CPU time.
    Background,
}

impl PriorityClass {
    /// `realtime`, `normal` or `background`, as launch files spell it.
    pub const fn name(self) -> &'static str {
        match self {
            PriorityClass::Realtime => "realtime",
            PriorityClass::Normal => "normal",
            PriorityClass::Background => "background",
        }
    }
}

impl std::str::FromStr for PriorityClass {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        [PriorityClass::Realtime, PriorityClass::Normal, PriorityClass::Background]
            .into_iter()
            .find(|c| c.name() == s)
            .ok_or_else(|| format!("unknown priority class {s:?} (realtime, normal, background)"))
    }
}

/// The scheduling a thread has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scheduling {
    /// SCHED_FIFO at this priority (1–99).
    Fifo(i32),
    /// SCHED_OTHER at this nice value.
    Other(i32),
    /// SCHED_IDLE.
    Idle,
    /// Any other policy (raw `sched_getscheduler` value).
    Unknown(i32),
}

/// What `apply_to_current_thread` asked for and got.
#[derive(Debug)]
pub struct Outcome {
    /// The class asked for.
    pub wanted: PriorityClass,
    /// The scheduling the thread has now.
    pub granted: Scheduling,
    /// Why the class could not be had as asked (`None`: it was).
    pub fallback: Option<String>,
}

impl Outcome {
    /// Logs the outcome: info when granted, a warning naming the fallback otherwise.
    pub fn log(&self, what: &str) {
        match &self.fallback {
            None => tracing::info!(class = self.wanted.name(), granted = ?self.granted, "{what}"),
            Some(why) => tracing::warn!(
                class = self.wanted.name(),
                granted = ?self.granted,
                "{what}: {why}"
            ),
        }
    }
}

/// SCHED_FIFO priority of the control path: above the drivers' default threads, below the
/// kernel's own real-time threads (which use 50 and up).
pub const CONTROL_FIFO_PRIORITY: i32 = 40;

/// SCHED_FIFO priority of the driver threads (camera capture, sonar, base): above inference, so
/// a reading or a drive command is never queued behind a control step.
pub const DRIVER_FIFO_PRIORITY: i32 = 45;

/// Applies `realtime` to the calling thread when the launcher asked for it
/// (`MS3L_PRIORITY_CLASS=realtime`, from a launch file's `priority = "realtime"`), logging what
/// was granted; nothing otherwise. For processes whose loop is their main thread.
pub fn apply_requested_realtime(fifo_priority: i32, what: &str) {
    if std::env::var("MS3L_PRIORITY_CLASS").as_deref() == Ok("realtime") {
        apply_to_current_thread(PriorityClass::Realtime, fifo_priority).log(what);
    }
}

/// The calling thread's kernel id.
fn tid() -> libc::pid_t {
    nix::unistd::gettid().as_raw()
}

/// The calling thread's scheduling.
pub fn current_thread() -> Scheduling {
    // SAFETY: 0 names the calling thread; the calls only read.
    let policy = unsafe { libc::sched_getscheduler(0) };
    match policy {
        libc::SCHED_FIFO => {
            let mut param = libc::sched_param { sched_priority: 0 };
            // SAFETY: writes into `param`, which we own.
            unsafe { libc::sched_getparam(0, &mut param) };
            Scheduling::Fifo(param.sched_priority)
        }
        libc::SCHED_IDLE => Scheduling::Idle,
        libc::SCHED_OTHER => {
            // SAFETY: reads the calling thread's nice value (by its tid, as Linux allows).
            let nice = unsafe { libc::getpriority(libc::PRIO_PROCESS, tid() as libc::id_t) };
            Scheduling::Other(nice)
        }
        other => Scheduling::Unknown(other),
    }
}

fn set_policy(policy: libc::c_int, priority: i32) -> io::Result<()> {
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: 0 names the calling thread (Linux schedules threads individually).
    if unsafe { libc::sched_setscheduler(0, policy, &param) } == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

/// What `enter_background` got.
#[derive(Debug)]
pub enum Background {
    /// SCHED_IDLE.
    Idle,
    /// SCHED_IDLE was refused (why); nice 19 instead.
    Niced(io::Error),
    /// Both were refused (why SCHED_IDLE was); normal priority.
    Refused(io::Error),
}

/// SCHED_IDLE for the calling thread, else nice 19. Allocation-free (only system calls), so a
/// launcher can also call it in a child between `fork` and `exec`, where it covers the whole
/// process and every thread it starts.
pub fn enter_background() -> Background {
    match set_policy(libc::SCHED_IDLE, 0) {
        Ok(()) => Background::Idle,
        // SAFETY: sets the calling thread's nice value (by its tid).
        Err(e)
            if unsafe { libc::setpriority(libc::PRIO_PROCESS, tid() as libc::id_t, 19) } == 0 =>
        {
            Background::Niced(e)
        }
        Err(e) => Background::Refused(e),
    }
}

/// SCHED_IDLE (else nice 19) for every thread of process `pid`, and so for every thread they
/// start later: what a launcher does to a child once it has started up. The threads are listed
/// twice, so one started while the first pass ran is not missed. Returns the threads moved.
pub fn move_to_background(pid: u32) -> io::Result<usize> {
    let tasks = std::path::PathBuf::from(format!("/proc/{pid}/task"));
    let mut moved = std::collections::BTreeSet::new();
    for _ in 0..2 {
        for entry in std::fs::read_dir(&tasks)? {
            let Some(tid) = entry?.file_name().to_str().and_then(|t| t.parse::<libc::pid_t>().ok())
            else {
                continue;
            };
            if moved.contains(&tid) {
                continue;
            }
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: changes the scheduling of one thread of a process this user owns.
            let idle = unsafe { libc::sched_setscheduler(tid, libc::SCHED_IDLE, &param) } == 0;
            // SAFETY: sets one thread's nice value by its tid, as Linux allows.
            if idle || unsafe { libc::setpriority(libc::PRIO_PROCESS, tid as libc::id_t, 19) } == 0
            {
                moved.insert(tid);
            } else {
                let e = io::Error::last_os_error();
                // A thread that ended between the listing and the call has nothing to move.
                if e.raw_os_error() != Some(libc::ESRCH) {
                    return Err(e);
                }
            }
        }
    }
    Ok(moved.len())
}

/// Puts the calling thread in `class`. `fifo_priority` is used for `Realtime` (1–99).
pub fn apply_to_current_thread(class: PriorityClass, fifo_priority: i32) -> Outcome {
    let fallback = match class {
        PriorityClass::Normal => None,
        PriorityClass::Realtime => {
            set_policy(libc::SCHED_FIFO, fifo_priority.clamp(1, 99)).err().map(|e| {
                format!(
                    "SCHED_FIFO refused ({e}; RLIMIT_RTPRIO {}): running at normal priority \
                     (`ms3l doctor` says how to permit it)",
                    rtprio_limit()
                )
            })
        }
        PriorityClass::Background => match enter_background() {
            Background::Idle => None,
            Background::Niced(e) => Some(format!("SCHED_IDLE refused ({e}): running at nice 19")),
            Background::Refused(e) => Some(format!(
                "SCHED_IDLE refused ({e}) and so was nice 19: running at normal priority"
            )),
        },
    };
    Outcome { wanted: class, granted: current_thread(), fallback }
}

/// The soft RLIMIT_RTPRIO: the highest SCHED_FIFO priority an unprivileged process may take.
pub fn rtprio_limit() -> u64 {
    // An error cannot happen for a valid resource; 0 (no real-time priority) is the safe reading.
    getrlimit(Resource::RLIMIT_RTPRIO).map_or(0, |(soft, _hard)| soft)
}

/// Whether this process may use SCHED_FIFO, tried on a scratch thread so the caller's own
/// scheduling is never changed.
pub fn fifo_permitted() -> bool {
    std::thread::spawn(|| set_policy(libc::SCHED_FIFO, 1).is_ok()).join().unwrap_or(false)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_a_thread<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        std::thread::spawn(f).join().unwrap()
    }

    #[test]
    fn background_threads_run_idle_or_niced_and_others_are_untouched() {
        let before = current_thread();
        let (outcome, now) = on_a_thread(|| {
            let o = apply_to_current_thread(PriorityClass::Background, 0);
            (o, current_thread())
        });
        assert_eq!(outcome.granted, now);
        match outcome.fallback {
            None => assert_eq!(now, Scheduling::Idle),
            Some(why) => assert!(matches!(now, Scheduling::Other(19)), "{why}: {now:?}"),
        }
        assert_eq!(current_thread(), before, "only the thread that asked changed");
    }

    #[test]
    fn a_process_moved_to_the_background_has_every_thread_idle_or_niced() {
        // A child with four threads, started at normal priority.
        let mut child = std::process::Command::new("python3")
            .args([
                "-c",
                "import threading, time\n\
                 [threading.Thread(target=time.sleep, args=(20,)).start() for _ in range(3)]\n\
                 time.sleep(20)",
            ])
            .spawn()
            .unwrap();
        let tasks = std::path::PathBuf::from(format!("/proc/{}/task", child.id()));
        let tids = || -> Vec<libc::pid_t> {
            std::fs::read_dir(&tasks)
                .unwrap()
                .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
                .collect()
        };
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while tids().len() < 4 && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert_eq!(tids().len(), 4);
        // SAFETY: reads the scheduling of the child's threads.
        let policy = |tid| unsafe { libc::sched_getscheduler(tid) };
        assert!(tids().into_iter().all(|t| policy(t) == libc::SCHED_OTHER));
        assert_eq!(move_to_background(child.id()).unwrap(), 4);
        for tid in tids() {
            // SAFETY: reads one thread's nice value.
            let nice = unsafe { libc::getpriority(libc::PRIO_PROCESS, tid as libc::id_t) };
            assert!(policy(tid) == libc::SCHED_IDLE || nice == 19, "thread {tid}");
        }
        let _ = child.kill();
        let _ = child.wait();
        assert!(move_to_background(child.id()).is_err(), "no such process any more");
    }

    #[test]
    fn realtime_is_fifo_where_permitted_and_a_named_fallback_elsewhere() {
        let permitted = fifo_permitted();
        let outcome = on_a_thread(|| apply_to_current_thread(PriorityClass::Realtime, 7));
        if permitted {
            assert_eq!(outcome.granted, Scheduling::Fifo(7));
            assert!(outcome.fallback.is_none());
        } else {
            assert!(matches!(outcome.granted, Scheduling::Other(_)));
            assert!(outcome.fallback.unwrap().contains("SCHED_FIFO refused"));
        }
        let normal = on_a_thread(|| apply_to_current_thread(PriorityClass::Normal, 7));
        assert!(matches!(normal.granted, Scheduling::Other(_)) && normal.fallback.is_none());
    }

    #[test]
    fn classes_parse_from_their_names() {
        for c in [PriorityClass::Realtime, PriorityClass::Normal, PriorityClass::Background] {
            assert_eq!(c.name().parse::<PriorityClass>(), Ok(c));
        }
        assert!("rt".parse::<PriorityClass>().unwrap_err().contains("realtime"));
    }
}
