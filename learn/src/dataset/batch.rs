//! Batches on the training device: a sample set as tensors, gathered by index.

use tch::{Device, Kind, Tensor};

use super::SampleSet;

/// A sample set as tensors on the training device: batches are gathered by index.
#[derive(Debug)]
pub struct Batches {
    /// u8 [N, 3, S, S].
    images: Tensor,
    /// f32 [N, 2].
    labels: Tensor,
}

impl Batches {
    /// Copies `set` to `device`; an error when its buffers disagree with its length and side.
    pub fn new(set: &SampleSet, device: Device) -> Result<Self, tch::TchError> {
        let (n, s) = (set.len() as i64, set.side as i64);
        let images = Tensor::from_slice(&set.images).f_view([n, 3, s, s])?.to_device(device);
        let flat: &[f32] = bytemuck::cast_slice(&set.labels);
        let labels = Tensor::from_slice(flat).f_view([n, 2])?.to_device(device);
        Ok(Self { images, labels })
    }

    /// Number of samples N.
    pub fn len(&self) -> i64 {
        self.labels.size()[0]
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// (images f32 [B, 3, S, S] in [0, 1], labels [B, 2]) for the sample indices `idx` (i64).
    pub fn get(&self, idx: &Tensor) -> Result<(Tensor, Tensor), tch::TchError> {
        let x = self.images.f_index_select(0, idx)?.to_kind(Kind::Float) / 255.0;
        Ok((x, self.labels.f_index_select(0, idx)?))
    }
}
