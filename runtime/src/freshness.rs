//! The newest reading of a topic together with its birth stamp: a reading older than its topic's
//! limit is no reading (a stale gamepad command is no command, a stale sonar range is no range).

/// The latest value of one input and when it was born (`Header::stamp_ns`, CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, PartialEq)]
pub struct Latest<T> {
    max_age_ns: u64,
    value: Option<(T, u64)>,
}

impl<T> Latest<T> {
    /// Empty, accepting readings up to `max_age_ns` old.
    pub fn new(max_age_ns: u64) -> Self {
        Self { max_age_ns, value: None }
    }

    /// Replaces the reading unless it is older than the one held (an out-of-order sample). A
    /// reading more than the age limit older than the held one means the clock restarted (the
    /// simulator's clock starts again at 0 with every episode): it replaces the held one, which
    /// belongs to the clock's previous run.
    pub fn update(&mut self, value: T, stamp_ns: u64) {
        let replaces = self
            .value
            .as_ref()
            .is_none_or(|(_, held)| stamp_ns >= *held || held - stamp_ns > self.max_age_ns);
        if replaces {
            self.value = Some((value, stamp_ns));
        }
    }

    /// The reading when it is at most `max_age_ns` old at `now_ns`; `None` when stale or absent.
    /// A stamp slightly in the future (clock skew) counts as age 0; one more than the limit ahead
    /// is from the clock's previous run and is no reading.
    pub fn get(&self, now_ns: u64) -> Option<&T> {
        let (value, stamp) = self.value.as_ref()?;
        let fresh = now_ns.saturating_sub(*stamp) <= self.max_age_ns
            && stamp.saturating_sub(now_ns) <= self.max_age_ns;
        fresh.then_some(value)
    }

    /// Age of the held reading at `now_ns` (ns), fresh or not.
    pub fn age_ns(&self, now_ns: u64) -> Option<u64> {
        self.value.as_ref().map(|(_, stamp)| now_ns.saturating_sub(*stamp))
    }

    /// Forgets the reading.
    pub fn clear(&mut self) {
        self.value = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_reading_is_given_only_while_fresh() {
        let mut sonar = Latest::new(100 * MS);
        assert_eq!(sonar.get(0), None);
        sonar.update(1.5f32, 10 * MS);
        assert_eq!(sonar.get(10 * MS), Some(&1.5));
        assert_eq!(sonar.get(110 * MS), Some(&1.5), "exactly at the limit");
        assert_eq!(sonar.get(110 * MS + 1), None, "one nanosecond past it");
        assert_eq!(sonar.age_ns(150 * MS), Some(140 * MS));
        // A stamp ahead of `now` (clock skew) is not "negative age".
        assert_eq!(sonar.get(5 * MS), Some(&1.5));
    }

    #[test]
    fn an_older_sample_does_not_replace_a_newer_one() {
        let mut cmd = Latest::new(50 * MS);
        cmd.update("new", 20 * MS);
        cmd.update("late", 10 * MS);
        assert_eq!(cmd.get(20 * MS), Some(&"new"));
        cmd.update("newer", 20 * MS);
        assert_eq!(cmd.get(20 * MS), Some(&"newer"), "same stamp replaces");
        cmd.clear();
        assert_eq!(cmd.get(20 * MS), None);
    }

    #[test]
    fn a_clock_restart_forgets_the_previous_runs_reading() {
        // The simulator's clock starts at 0 with every episode; the last gamepad command of a
        // 90 s episode must not drive the next one (it did: the demo's reversed drive replayed
        // the forward drive's last command for 45 s).
        let mut cmd = Latest::new(250 * MS);
        cmd.update("end of episode 1", 90_000 * MS);
        assert_eq!(cmd.get(33 * MS), None, "a reading 90 s in the future is not fresh");
        cmd.update("episode 2", 20 * MS);
        assert_eq!(cmd.get(33 * MS), Some(&"episode 2"));
        // Ordinary reordering within the limit is still refused.
        cmd.update("late", 10 * MS);
        assert_eq!(cmd.get(33 * MS), Some(&"episode 2"));
        // Skew within the limit stays fresh.
        cmd.update("ahead", 200 * MS);
        assert_eq!(cmd.get(33 * MS), Some(&"ahead"));
    }
}
