//! Room in `/dev/shm` for a process set's topics. iceoryx2 sizes each shared-memory segment with
//! `ftruncate` and maps it; tmpfs hands out pages only when they are first written, so a segment
//! larger than what is left is created without complaint and the publisher dies of SIGBUS on its
//! first write, minutes into a run. The launcher and the doctor check the room before that.

use std::path::Path;

use ms3l_ipc::ImageLimits;
use ms3l_ipc::topics::shared_memory_plan;
use nix::sys::statvfs::statvfs;

/// Where iceoryx2 puts its shared memory on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// The size and free space of a file system against what the topics need, in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ShmRoom {
    /// The file system's size.
    pub total: u64,
    /// What an unprivileged writer may still use.
    pub available: u64,
    /// What one publisher of every topic pre-allocates at the set's image limits.
    pub need: u64,
}

/// How the room compares with the need.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// At least twice the need (a restart overlapping its predecessor's cleanup needs a second set).
    Enough,
    /// Enough for one set, not for a restart that overlaps its predecessor's cleanup.
    Tight,
    /// Less than one set needs: a publisher would die of SIGBUS.
    TooLittle,
}

/// The size and free space of the file system holding `path` (statvfs).
pub fn fs_space(path: &Path) -> std::io::Result<(u64, u64)> {
    let st = statvfs(path).map_err(std::io::Error::from)?;
    let block = st.fragment_size() as u64;
    Ok((st.blocks() as u64 * block, st.blocks_available() as u64 * block))
}

/// The room in [`SHM_DIR`] for topics whose images are at most `limits`.
pub fn room(limits: ImageLimits) -> std::io::Result<ShmRoom> {
    let (total, available) = fs_space(Path::new(SHM_DIR))?;
    Ok(ShmRoom { total, available, need: need(limits) })
}

/// Bytes one publisher of every topic pre-allocates at `limits`.
pub fn need(limits: ImageLimits) -> u64 {
    shared_memory_plan(limits).iter().map(|(_, b)| *b as u64).sum()
}

impl ShmRoom {
    /// How the room compares with the need.
    pub fn verdict(&self) -> Verdict {
        if self.available < self.need {
            Verdict::TooLittle
        } else if self.available < 2 * self.need {
            Verdict::Tight
        } else {
            Verdict::Enough
        }
    }

    /// `/dev/shm 64 MiB total, 64 MiB free; topics need 203 MiB`.
    pub fn detail(&self) -> String {
        let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
        format!(
            "{SHM_DIR} {:.0} MiB total, {:.0} MiB free; topics need {:.0} MiB",
            mib(self.total),
            mib(self.available),
            mib(self.need)
        )
    }

    /// How to make room: twice the need, rounded up to whole GiB.
    pub fn fix(&self) -> String {
        let want_gib = (2 * self.need).div_ceil(1 << 30).max(1);
        format!(
            "sudo mount -o remount,size={want_gib}G {SHM_DIR} (persist in /etc/fstab); \
             in Docker: --shm-size={want_gib}g or --ipc=host"
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIB: u64 = 1 << 20;

    #[test]
    fn the_room_is_judged_against_one_and_two_sets() {
        let room = |available| ShmRoom { total: available, available, need: 200 * MIB };
        assert_eq!(room(1000 * MIB).verdict(), Verdict::Enough);
        assert_eq!(room(300 * MIB).verdict(), Verdict::Tight);
        let small = room(64 * MIB);
        assert_eq!(small.verdict(), Verdict::TooLittle);
        assert!(small.fix().contains("size=1G"), "{}", small.fix());
        assert!(small.detail().contains("64 MiB total"), "{}", small.detail());
    }

    #[test]
    fn dev_shm_is_measured_and_hd720_needs_hundreds_of_mib() {
        let r = room(ImageLimits::default()).unwrap();
        assert!(r.total > 0 && r.available <= r.total);
        assert!(fs_space(Path::new("/does/not/exist")).is_err());
        // Two HD720 image topics at 33 samples a publisher: far past Docker's 64 MiB default.
        assert!(r.need > 150 * MIB && r.need < 1024 * MIB, "{}", r.need);
        let small = need(ImageLimits { width: 336, height: 188 });
        assert!(small < r.need / 10, "{small}");
    }
}
