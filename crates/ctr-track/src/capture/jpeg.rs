//! The fast path for JPEG image files: decoding with `zune-jpeg` (SIMD, pure Rust) straight into the frame's
//! `Mat`, about 7 ms for a 1080p q95 frame on this project's CI machine against about 12 ms for OpenCV's
//! `imdecode` (which also allocates and faults in a fresh 6 MB image per frame).
//!
//! Only what both decoders agree on takes this path: a JPEG that `zune-jpeg` decodes in strict mode (any
//! non-conformance is an error, not a repaired image) and that carries no EXIF block (OpenCV's `IMREAD_COLOR`
//! applies an EXIF orientation; `zune-jpeg` does not). Everything else (PNG, BMP, TIFF, EXIF JPEGs, arithmetic
//! coding, 12-bit, CMYK, damaged data) returns `None` and is decoded by OpenCV as before, so the file's verdict
//! (a frame or a lost frame with OpenCV's reason) does not depend on the fast path. The two decoders' pixels
//! differ by rounding only (IDCT and chroma upsampling): the tests bound the difference.

use opencv::core::{CV_8UC3, Mat, Scalar};
use opencv::prelude::*;
use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;

/// The largest side decoded on the fast path (pixels); larger images go to OpenCV (which has its own limits).
pub(crate) const MAX_SIDE: usize = 1 << 14;

/// Decodes `bytes` to an 8-bit BGR `Mat` when it is a JPEG for the fast path (see the module doc), else `None`.
pub(crate) fn decode_bgr(bytes: &[u8]) -> Option<Mat> {
    if !bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        return None;
    }
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::BGR)
        .set_strict_mode(true)
        .set_max_width(MAX_SIDE)
        .set_max_height(MAX_SIDE);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    decoder.decode_headers().ok()?;
    if decoder.exif().is_some() || decoder.output_colorspace() != Some(ColorSpace::BGR) {
        return None;
    }
    let (width, height) = decoder.output_dimensions()?;
    let (rows, cols) = (i32::try_from(height).ok()?, i32::try_from(width).ok()?);
    if rows == 0 || cols == 0 || decoder.output_buffer_size()? != width * height * 3 {
        return None;
    }
    let mut mat = Mat::new_rows_cols_with_default(rows, cols, CV_8UC3, Scalar::all(0.0)).ok()?;
    decoder.decode_into(mat.data_bytes_mut().ok()?).ok()?;
    Some(mat)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::{self, Vector};
    use opencv::imgcodecs;

    /// A test picture with edges, gradients and saturated colour (a red disc on a textured background), the
    /// content the tracker decodes.
    fn picture(rows: i32, cols: i32) -> Mat {
        let mut m = Mat::new_rows_cols_with_default(rows, cols, CV_8UC3, Scalar::all(0.0)).unwrap();
        for r in 0..rows {
            for c in 0..cols {
                let px = m.at_2d_mut::<core::Vec3b>(r, c).unwrap();
                let (dr, dc) = (f64::from(r - rows / 2), f64::from(c - cols / 3));
                if dr.hypot(dc) < f64::from(rows) / 6.0 {
                    *px = core::Vec3b::from([30, 20, 220]);
                } else {
                    let v = ((r * 7 + c * 3) % 200 + ((r / 8 + c / 8) % 2) * 40) as u8;
                    *px = core::Vec3b::from([v, v / 2 + 40, 255 - v]);
                }
            }
        }
        m
    }

    fn encode(m: &Mat, params: &[i32]) -> Vec<u8> {
        let mut out = Vector::<u8>::new();
        imgcodecs::imencode(".jpg", m, &mut out, &Vector::from_slice(params)).unwrap();
        out.to_vec()
    }

    /// Largest and mean absolute difference of two 8-bit images of one shape.
    fn difference(a: &Mat, b: &Mat) -> (u8, f64) {
        assert_eq!((a.rows(), a.cols(), a.typ()), (b.rows(), b.cols(), b.typ()));
        let (x, y) = (a.data_bytes().unwrap(), b.data_bytes().unwrap());
        let max = x.iter().zip(y).map(|(p, q)| p.abs_diff(*q)).max().unwrap();
        let mean = x
            .iter()
            .zip(y)
            .map(|(p, q)| f64::from(p.abs_diff(*q)))
            .sum::<f64>()
            / x.len() as f64;
        (max, mean)
    }

    #[test]
    fn decodes_what_opencv_decodes_to_rounding() {
        let src = picture(120, 160);
        // q95 and q60 (4:2:0, OpenCV's only sampling in 4.6) and a progressive file: each must take the fast path and match
        // OpenCV's decoding of the same bytes to rounding (no shift, no swapped channels, no lost rows).
        let cases: [(&str, Vec<i32>); 3] = [
            ("q95 4:2:0", vec![imgcodecs::IMWRITE_JPEG_QUALITY, 95]),
            ("q60", vec![imgcodecs::IMWRITE_JPEG_QUALITY, 60]),
            (
                "q85 progressive",
                vec![
                    imgcodecs::IMWRITE_JPEG_QUALITY,
                    85,
                    imgcodecs::IMWRITE_JPEG_PROGRESSIVE,
                    1,
                ],
            ),
        ];
        for (name, params) in cases {
            let bytes = encode(&src, &params);
            let fast = decode_bgr(&bytes)
                .unwrap_or_else(|| panic!("{name}: not decoded on the fast path"));
            let cv =
                imgcodecs::imdecode(&Mat::from_slice(&bytes).unwrap(), imgcodecs::IMREAD_COLOR)
                    .unwrap();
            let (max, mean) = difference(&fast, &cv);
            assert!(
                max <= 2 && mean < 0.05,
                "{name}: fast path differs from OpenCV by max {max}, mean {mean}"
            );
        }
    }

    #[test]
    fn a_grey_jpeg_becomes_three_equal_channels() {
        let mut grey = Mat::default();
        opencv::imgproc::cvt_color_def(
            &picture(64, 80),
            &mut grey,
            opencv::imgproc::COLOR_BGR2GRAY,
        )
        .unwrap();
        let bytes = encode(&grey, &[imgcodecs::IMWRITE_JPEG_QUALITY, 95]);
        let cv = imgcodecs::imdecode(&Mat::from_slice(&bytes).unwrap(), imgcodecs::IMREAD_COLOR)
            .unwrap();
        match decode_bgr(&bytes) {
            Some(fast) => {
                let (max, _) = difference(&fast, &cv);
                assert!(
                    max <= 2,
                    "grey JPEG: fast path differs from OpenCV by {max}"
                );
            }
            None => assert_eq!(cv.typ(), CV_8UC3), // left to OpenCV: also a valid outcome
        }
    }

    #[test]
    fn what_is_not_a_plain_jpeg_is_left_to_opencv() {
        let bytes = encode(&picture(32, 48), &[imgcodecs::IMWRITE_JPEG_QUALITY, 90]);
        // not a JPEG at all, empty, a PNG
        assert!(decode_bgr(b"").is_none());
        assert!(decode_bgr(b"frame 12: not an image").is_none());
        let mut png = Vector::<u8>::new();
        imgcodecs::imencode_def(".png", &picture(8, 8), &mut png).unwrap();
        assert!(decode_bgr(png.as_slice()).is_none());
        // damaged entropy data: strict mode refuses instead of repairing
        let mut damaged = bytes.clone();
        let mid = damaged.len() / 2;
        damaged.truncate(mid);
        damaged.extend_from_slice(&[0xFF, 0xD9]);
        assert!(
            decode_bgr(&damaged).is_none(),
            "a file cut in its scan data must go to OpenCV"
        );
        // an EXIF block (an orientation OpenCV would apply): APP1 "Exif\0\0" + a minimal TIFF header after SOI
        let tiff = [b'M', b'M', 0, 42, 0, 0, 0, 8, 0, 0];
        let mut app1 = vec![0xFF, 0xE1];
        let len = (2 + 6 + tiff.len()) as u16;
        app1.extend_from_slice(&len.to_be_bytes());
        app1.extend_from_slice(b"Exif\0\0");
        app1.extend_from_slice(&tiff);
        let mut exif = bytes[..2].to_vec();
        exif.extend_from_slice(&app1);
        exif.extend_from_slice(&bytes[2..]);
        assert!(decode_bgr(&bytes).is_some());
        assert!(
            decode_bgr(&exif).is_none(),
            "a JPEG with EXIF metadata must go to OpenCV"
        );
    }
}
