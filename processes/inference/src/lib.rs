//! The logic of `ms3l-inference` that is not wiring: loading announced weights off the control
//! thread, and the operator's overrides applied to what the control step decided.

pub mod camera;
pub mod control_loop;
pub mod copying;

use std::path::{Path, PathBuf};
use std::sync::mpsc;

use ms3l_learn::policy::Policy;
use ms3l_runtime::logging::error_chain;
use ms3l_schemas::{BaseCmd, CommandSource, LabelOrigin, ModelAnnounce, PolicyDecision};

/// Networks loaded in the background, ready to be swapped in between two frames.
pub struct LoadedModel {
    /// `ModelAnnounce::version`.
    pub version: u64,
    /// MS3L iteration that trained them.
    pub iteration: u32,
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// The networks.
    pub policy: Policy,
}

/// Loads announced checkpoints on a thread of its own, so the control loop never waits for disk
/// or for libtorch to build a network. Announcements are handled in order; when several queue up
/// only the newest is loaded.
pub struct ModelLoader {
    requests: mpsc::Sender<ModelAnnounce>,
    /// Each answer with the number of requests it settles (queued ones are skipped for the newest).
    loaded: mpsc::Receiver<(usize, Result<LoadedModel, String>)>,
    /// Requests not yet answered.
    pending: usize,
}

/// The checkpoint folder an announcement names (the navigation net's folder; both files of a
/// checkpoint live side by side).
pub fn checkpoint_dir(announce: &ModelAnnounce) -> Result<PathBuf, String> {
    let nav = announce.nav_path.as_str().map_err(|e| format!("nav_path: {e}"))?;
    let record = announce.record_path.as_str().map_err(|e| format!("record_path: {e}"))?;
    let dir = Path::new(nav).parent().unwrap_or(Path::new("."));
    if Path::new(record).parent() != Some(dir) {
        return Err(format!("nav {nav:?} and record {record:?} are not one checkpoint"));
    }
    Ok(dir.to_path_buf())
}

impl ModelLoader {
    /// Starts the loading thread (at the caller's scheduling class: start it before the control
    /// thread takes SCHED_FIFO, so loading never competes with the loop at real-time priority).
    pub fn spawn(device: tch::Device) -> std::io::Result<Self> {
        let (requests, inbox) = mpsc::channel::<ModelAnnounce>();
        let (done, loaded) = mpsc::channel();
        std::thread::Builder::new().name("model-loader".into()).spawn(move || {
            while let Ok(mut announce) = inbox.recv() {
                // Only the newest of what queued up is worth loading.
                let mut settles = 1;
                while let Ok(newer) = inbox.try_recv() {
                    announce = newer;
                    settles += 1;
                }
                let result = checkpoint_dir(&announce).and_then(|dir| {
                    Policy::load(&dir, device)
                        .map(|(policy, meta)| LoadedModel {
                            version: announce.version,
                            iteration: meta.iteration,
                            dir: dir.clone(),
                            policy,
                        })
                        .map_err(|e| format!("{}: {}", dir.display(), error_chain(&e)))
                });
                if done.send((settles, result)).is_err() {
                    return;
                }
            }
        })?;
        Ok(Self { requests, loaded, pending: 0 })
    }

    /// Asks for `announce` to be loaded.
    pub fn request(&mut self, announce: ModelAnnounce) {
        // The thread only ends when this loader is dropped, so a send cannot fail before.
        if self.requests.send(announce).is_ok() {
            self.pending += 1;
        }
    }

    /// Requests still loading.
    pub fn pending(&self) -> usize {
        self.pending
    }

    fn answered(
        &mut self,
        r: Option<(usize, Result<LoadedModel, String>)>,
    ) -> Option<Result<LoadedModel, String>> {
        let (settles, result) = r?;
        self.pending = self.pending.saturating_sub(settles);
        Some(result)
    }

    /// A model that finished loading (or failed to), without waiting.
    pub fn poll(&mut self) -> Option<Result<LoadedModel, String>> {
        let r = self.loaded.try_recv().ok();
        self.answered(r)
    }

    /// Waits up to `timeout` for the next loaded model: between episodes, so the first frame of
    /// the next one already runs the announced networks.
    pub fn wait_timeout(
        &mut self,
        timeout: std::time::Duration,
    ) -> Option<Result<LoadedModel, String>> {
        let r = self.loaded.recv_timeout(timeout).ok();
        self.answered(r)
    }

    /// Waits for the next loaded model (start-up, tests).
    pub fn wait(&mut self) -> Option<Result<LoadedModel, String>> {
        let r = self.loaded.recv().ok();
        self.answered(r)
    }
}

/// When to busy-poll for the next camera frame instead of sleeping on its event. A thread that
/// slept a whole frame period wakes late on a machine whose idle CPUs halt (on the 2-core VM:
/// 64 B Unix-socket wake-up p50 118 µs after a 33 ms sleep against 15 µs back to back, `ms3l bench
/// ipc --gap-us 33333`), so inference sleeps until shortly before the next frame is due and spins
/// from there. The period is learnt from the frames' own stamps; a frame later than the window
/// falls back to sleeping, so a stalled camera costs no more than one window of spinning.
#[derive(Debug, Clone)]
pub struct FramePacer {
    lead_ns: u64,
    period_ns: Option<f64>,
    last_stamp_ns: Option<u64>,
    /// Gaps of more than 1.5 periods in a row: a few mean the rate changed, not a drop.
    long_gaps: u32,
}

impl FramePacer {
    /// Spins from `lead` before a frame is due to `lead` after; a zero lead never spins.
    pub fn new(lead: std::time::Duration) -> Self {
        Self {
            lead_ns: u64::try_from(lead.as_nanos()).unwrap_or(u64::MAX),
            period_ns: None,
            last_stamp_ns: None,
            long_gaps: 0,
        }
    }

    /// Learns from a frame's capture stamp (ns, CLOCK_MONOTONIC). A gap of more than 1.5 periods
    /// (a dropped frame, a paused episode) leaves the period as it is; three in a row mean the
    /// rate changed, and the next plausible gap seeds the period anew.
    pub fn observe(&mut self, stamp_ns: u64) {
        if let Some(last) = self.last_stamp_ns.filter(|&last| stamp_ns > last) {
            let delta = (stamp_ns - last) as f64;
            // A camera's period lies between 5 ms (200 fps) and 1 s.
            let plausible = (5e6..1e9).contains(&delta);
            self.period_ns = match self.period_ns {
                Some(p) if delta < 1.5 * p => {
                    self.long_gaps = 0;
                    Some(p + 0.05 * (delta - p))
                }
                Some(_) if self.long_gaps >= 3 && plausible => {
                    self.long_gaps = 0;
                    Some(delta)
                }
                Some(p) => {
                    self.long_gaps += 1;
                    Some(p)
                }
                None if plausible => Some(delta),
                None => None,
            };
        }
        self.last_stamp_ns = Some(stamp_ns);
    }

    /// Forgets the frames seen (a new producer), keeping the lead.
    pub fn reset(&mut self) {
        *self = Self::new(std::time::Duration::from_nanos(self.lead_ns));
    }

    /// The learnt frame period (ns).
    pub fn period_ns(&self) -> Option<f64> {
        self.period_ns
    }

    /// The busy-poll window `(start, end)` for the next frame (ns), once the period is known.
    pub fn window(&self) -> Option<(u64, u64)> {
        if self.lead_ns == 0 {
            return None;
        }
        let due = self.last_stamp_ns? + self.period_ns? as u64;
        Some((due.saturating_sub(self.lead_ns), due.saturating_add(self.lead_ns)))
    }
}

/// What the operator's buttons impose on a decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Overrides {
    /// E-stop held: zero velocity, source `Stop`, and the frame is not recorded.
    pub estop: bool,
    /// Recording switched off with the record button: the frame is not recorded.
    pub recording_off: bool,
}

/// Applies `overrides` to the step's command and decision, so `base/cmd`, `policy/decision` and
/// the recorder agree on what happened.
pub fn apply_overrides(cmd: &mut BaseCmd, decision: &mut PolicyDecision, overrides: Overrides) {
    if overrides.estop {
        *cmd = BaseCmd::new(0.0, 0.0, CommandSource::Stop);
        decision.executed_v = 0.0;
        decision.executed_omega = 0.0;
        decision.executed_source = CommandSource::Stop.raw();
    }
    if overrides.estop || overrides.recording_off {
        decision.flags &= !PolicyDecision::RECORDED;
        decision.label_v = 0.0;
        decision.label_omega = 0.0;
        decision.label_source = LabelOrigin::None.raw();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_schemas::FixedPath;

    #[test]
    fn the_pacer_learns_the_period_and_spins_around_the_next_frame() {
        use std::time::Duration;
        const MS: u64 = 1_000_000;
        let mut p = FramePacer::new(Duration::from_micros(1500));
        assert_eq!(p.window(), None, "nothing known yet");
        p.observe(100 * MS);
        assert_eq!(p.window(), None, "one frame gives no period");
        p.observe(133 * MS);
        assert_eq!(p.window(), Some((164_500_000, 167_500_000)));
        // Jitter moves the estimate slowly; a dropped frame (a 2-period gap) does not move it.
        p.observe(167 * MS);
        assert!((p.period_ns().unwrap() - 33.05e6).abs() < 1.0, "{:?}", p.period_ns());
        p.observe(233 * MS);
        assert!((p.period_ns().unwrap() - 33.05e6).abs() < 1.0);
        let (start, end) = p.window().unwrap();
        assert_eq!(
            (start, end),
            (233 * MS + 33_050_000 - 1_500_000, 233 * MS + 33_050_000 + 1_500_000)
        );
        // A clock that does not advance (a repeated stamp) teaches nothing.
        p.observe(233 * MS);
        assert!((p.period_ns().unwrap() - 33.05e6).abs() < 1.0);
        // The camera slows to 15 fps: three long gaps, then the period follows.
        let mut slower = FramePacer::new(Duration::from_millis(1));
        for i in 0..3 {
            slower.observe(i * 33 * MS);
        }
        for i in 1..=3 {
            slower.observe(66 * MS + i * 66 * MS);
            assert!((slower.period_ns().unwrap() - 33e6).abs() < 1.0, "gap {i} is a drop");
        }
        slower.observe(66 * MS + 4 * 66 * MS);
        assert!((slower.period_ns().unwrap() - 66e6).abs() < 1.0, "{:?}", slower.period_ns());
        // A new producer: nothing learnt survives.
        slower.reset();
        assert_eq!((slower.window(), slower.period_ns()), (None, None));
        // No lead, no spinning; a first gap outside 5 ms–1 s is no camera period.
        let mut off = FramePacer::new(Duration::ZERO);
        off.observe(0);
        off.observe(33 * MS);
        assert_eq!(off.window(), None);
        let mut odd = FramePacer::new(Duration::from_millis(1));
        odd.observe(0);
        odd.observe(MS);
        assert_eq!(odd.period_ns(), None);
    }

    #[test]
    fn the_estop_stops_and_unrecords_whatever_was_decided() {
        let mut cmd = BaseCmd::new(0.4, 1.0, CommandSource::Nav);
        let mut d = PolicyDecision {
            executed_v: 0.8,
            executed_omega: 0.2,
            executed_source: CommandSource::Nav.raw(),
            flags: PolicyDecision::RECORDED | PolicyDecision::HAS_NAV,
            label_v: 0.5,
            label_source: LabelOrigin::Sensor.raw(),
            ..Default::default()
        };
        apply_overrides(&mut cmd, &mut d, Overrides { estop: true, recording_off: false });
        assert_eq!(cmd, BaseCmd::new(0.0, 0.0, CommandSource::Stop));
        assert_eq!((d.executed_v, d.executed_source), (0.0, CommandSource::Stop.raw()));
        assert_eq!((d.label(), d.flags), (None, PolicyDecision::HAS_NAV));
        assert_eq!(d.label_source().unwrap(), LabelOrigin::None);
    }

    #[test]
    fn recording_off_keeps_the_command_and_drops_the_label() {
        let mut cmd = BaseCmd::new(0.4, 1.0, CommandSource::Human);
        let mut d = PolicyDecision { flags: PolicyDecision::RECORDED, ..Default::default() };
        apply_overrides(&mut cmd, &mut d, Overrides { estop: false, recording_off: true });
        assert_eq!(cmd, BaseCmd::new(0.4, 1.0, CommandSource::Human));
        assert_eq!(d.label(), None);
    }

    #[test]
    fn an_announcement_names_one_checkpoint_folder() {
        let mut a = ModelAnnounce {
            nav_path: FixedPath::new("runs/x/model-0002/nav.safetensors").unwrap(),
            record_path: FixedPath::new("runs/x/model-0002/record.safetensors").unwrap(),
            ..Default::default()
        };
        assert_eq!(checkpoint_dir(&a).unwrap(), Path::new("runs/x/model-0002"));
        a.record_path = FixedPath::new("runs/x/model-0001/record.safetensors").unwrap();
        assert!(checkpoint_dir(&a).unwrap_err().contains("not one checkpoint"));
    }

    #[test]
    fn a_missing_checkpoint_is_reported_not_fatal() {
        let mut loader = ModelLoader::spawn(tch::Device::Cpu).unwrap();
        loader.request(ModelAnnounce {
            version: 3,
            nav_path: FixedPath::new("/nonexistent/m/nav.safetensors").unwrap(),
            record_path: FixedPath::new("/nonexistent/m/record.safetensors").unwrap(),
            ..Default::default()
        });
        let err = loader.wait().unwrap().err().unwrap();
        assert!(err.contains("/nonexistent/m"), "{err}");
    }
}
