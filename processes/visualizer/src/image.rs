//! Camera frames to `foxglove.RawImage`. The frame is read in place from shared memory and copied
//! once into the message: the bytes have to leave the machine over a socket anyway, and the copy
//! lets the shared-memory sample go back to its publisher at once.

use foxglove::bytes::Bytes;
use foxglove::schemas::RawImage;
use ms3l_schemas::{ImageEncoding, ImageHeader};

use crate::{DepthColourMap, VisError, WallClock};

/// Frame id of both camera images: the depth map lies on the left camera's grid.
pub const CAMERA_FRAME: &str = "camera_left";

/// The `RawImage.encoding` name of an ms3l pixel encoding.
pub fn foxglove_encoding(encoding: ImageEncoding) -> &'static str {
    match encoding {
        ImageEncoding::Rgb8 => "rgb8",
        ImageEncoding::Bgr8 => "bgr8",
        ImageEncoding::Mono8 => "mono8",
        // Foxglove shows 32FC1 as grey levels over a range set in the panel.
        ImageEncoding::Depth32F => "32FC1",
    }
}

fn bad(image: &ImageHeader, why: String) -> VisError {
    VisError::BadImage { width: image.width, height: image.height, why }
}

/// The frame as it is (any encoding), stamped with its birth time on the wall clock.
pub fn raw_image(
    image: &ImageHeader,
    pixels: &[u8],
    clock: &WallClock,
) -> Result<RawImage, VisError> {
    let encoding = image.encoding().map_err(|e| bad(image, e.to_string()))?;
    let bytes = image.payload_bytes();
    if image.stride_bytes < image.width.saturating_mul(encoding.bytes_per_pixel()) {
        return Err(bad(image, format!("stride {} B is shorter than a row", image.stride_bytes)));
    }
    let data = pixels.get(..bytes).ok_or_else(|| {
        bad(image, format!("{} B of pixels, header says {bytes} B", pixels.len()))
    })?;
    Ok(RawImage {
        timestamp: Some(clock.timestamp(image.header.stamp_ns)),
        frame_id: CAMERA_FRAME.into(),
        width: image.width,
        height: image.height,
        encoding: foxglove_encoding(encoding).into(),
        step: image.stride_bytes,
        data: Bytes::copy_from_slice(data),
    })
}

/// A `Depth32F` frame colour-mapped to RGB8 with `map`.
pub fn depth_image(
    image: &ImageHeader,
    depth: &[f32],
    map: &DepthColourMap,
    clock: &WallClock,
) -> Result<RawImage, VisError> {
    if image.encoding().ok() != Some(ImageEncoding::Depth32F) {
        return Err(bad(image, format!("encoding {} is not Depth32F", image.encoding)));
    }
    let (width, height) = (image.width as usize, image.height as usize);
    let mut rgb = Vec::new();
    map.colourise(depth, width, height, image.stride_bytes as usize / 4, &mut rgb)?;
    Ok(RawImage {
        timestamp: Some(clock.timestamp(image.header.stamp_ns)),
        frame_id: CAMERA_FRAME.into(),
        width: image.width,
        height: image.height,
        encoding: "rgb8".into(),
        step: image.width * 3,
        // The Vec moves into `Bytes`: no second copy.
        data: Bytes::from(rgb),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ms3l_schemas::Header;

    fn header(width: u32, height: u32, encoding: ImageEncoding) -> ImageHeader {
        ImageHeader::packed(Header { stamp_ns: 42, ..Header::default() }, width, height, encoding)
    }

    #[test]
    fn rgb_frame_keeps_size_stride_and_pixels() {
        let clock = WallClock::with_offset(1_000_000_000);
        let mut h = header(2, 2, ImageEncoding::Rgb8);
        h.stride_bytes = 8; // two bytes of padding per row
        let pixels: Vec<u8> = (0..20).collect();
        let img = raw_image(&h, &pixels, &clock).unwrap();
        assert_eq!((img.width, img.height, img.step), (2, 2, 8));
        assert_eq!(img.encoding, "rgb8");
        assert_eq!(&img.data[..], &pixels[..16]);
        assert_eq!(img.timestamp.unwrap().total_nanos(), 1_000_000_042);
        assert_eq!(img.frame_id, CAMERA_FRAME);
    }

    #[test]
    fn short_payloads_and_bad_headers_are_errors_not_panics() {
        let clock = WallClock::with_offset(0);
        let h = header(4, 4, ImageEncoding::Rgb8);
        assert!(raw_image(&h, &[0; 47], &clock).is_err());
        let mut narrow = h;
        narrow.stride_bytes = 4;
        assert!(raw_image(&narrow, &[0; 100], &clock).is_err());
        let mut unknown = h;
        unknown.encoding = 77;
        assert!(raw_image(&unknown, &[0; 100], &clock).is_err());
        assert!(depth_image(&h, &[0.0; 16], &DepthColourMap::default(), &clock).is_err());
    }

    #[test]
    fn depth_frame_becomes_packed_rgb8() {
        let clock = WallClock::with_offset(0);
        let map = DepthColourMap::default();
        let h = header(3, 2, ImageEncoding::Depth32F);
        let depth = [1.0, f32::NAN, 2.0, 3.0, 4.0, 5.0];
        let img = depth_image(&h, &depth, &map, &clock).unwrap();
        assert_eq!((img.width, img.height, img.step), (3, 2, 9));
        assert_eq!(img.encoding, "rgb8");
        assert_eq!(img.data.len(), 18);
        assert_eq!(&img.data[0..3], &map.colour(1.0));
        assert_eq!(&img.data[3..6], &[0, 0, 0]);
        assert_eq!(&img.data[15..18], &map.colour(5.0));
    }
}
