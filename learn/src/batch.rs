//! Batches on the training device: a sample set as tensors, gathered by index.

use tch::{Device, Kind, Tensor};

use ms3l_formats::dataset::SampleSet;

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_is_the_gathered_samples_scaled_to_unit_range() {
        let side = 8;
        let n = 13;
        let set = SampleSet {
            side,
            images: (0..n * 3 * side * side).map(|k| (k % 251) as u8).collect(),
            labels: (0..n).map(|i| [i as f32 / 13.0, -(i as f32) / 26.0]).collect(),
            ..Default::default()
        };
        let batches = Batches::new(&set, Device::Cpu).unwrap();
        assert_eq!(batches.len(), 13);
        let idx = Tensor::from_slice(&[12i64, 0, 5]);
        let (x, y) = batches.get(&idx).unwrap();
        assert_eq!(x.size(), [3, 3, 8, 8]);
        let first = f64::try_from(x.get(1).get(0).get(0).get(0)).unwrap();
        assert!((first - set.image(0)[0] as f64 / 255.0).abs() < 1e-6);
        let last = f64::try_from(x.get(0).get(2).get(7).get(7)).unwrap();
        assert!((last - *set.image(12).last().unwrap() as f64 / 255.0).abs() < 1e-6);
        let y12: Vec<f32> = Vec::try_from(y.get(0)).unwrap();
        assert_eq!(y12, set.labels[12].to_vec());
    }

    #[test]
    fn buffers_that_disagree_with_the_length_are_an_error() {
        let set = SampleSet {
            side: 8,
            images: vec![0; 10],
            labels: vec![[0.0; 2]],
            ..Default::default()
        };
        assert!(Batches::new(&set, Device::Cpu).is_err());
    }
}
