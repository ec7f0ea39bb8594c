//! JPEG encoding of colour images: the one encoder behind the episode files'
//! `foxglove.CompressedImage` messages and the Rerun stream's camera images, and the one
//! decoder the episode reader reads them back with.

/// The JPEG quality the episode writer stores colour images at by default
/// ([`super::WriterOptions`]).
pub const RECORDED_JPEG_QUALITY: u8 = 90;

/// RGB8 pixels of `camera` (`width × height`) as JPEG with the given quality (1–100), 4:2:0
/// chroma subsampling (the `jpeg-encoder` crate, AVX2 where the CPU has it).
pub fn encode_jpeg(
    camera: &str,
    rgb: &[u8],
    width: u32,
    height: u32,
    quality: u8,
) -> Result<Vec<u8>, String> {
    let (Ok(w), Ok(h)) = (u16::try_from(width), u16::try_from(height)) else {
        return Err(format!("{camera}: {width}×{height} is too large for JPEG"));
    };
    let mut data = Vec::with_capacity(rgb.len() / 8);
    let mut encoder = jpeg_encoder::Encoder::new(&mut data, quality.clamp(1, 100));
    encoder.set_sampling_factor(jpeg_encoder::SamplingFactor::F_2_2);
    encoder
        .encode(rgb, w, h, jpeg_encoder::ColorType::Rgb)
        .map_err(|e| format!("JPEG encoding of {camera}: {e}"))?;
    Ok(data)
}

/// `rgb` as an episode stores and reads it back: encoded by [`encode_jpeg`] at `quality`,
/// decoded by the episode reader's decoder ([`decode_rgb8`]). A simulated
/// camera's frames pass through this so a policy sees in closed loop the same JPEG artefacts
/// it was trained on.
pub fn jpeg_round_trip(
    camera: &str,
    rgb: &[u8],
    width: u32,
    height: u32,
    quality: u8,
) -> Result<Vec<u8>, String> {
    let data = encode_jpeg(camera, rgb, width, height, quality)?;
    let (_, _, pixels) =
        decode_rgb8(&data).map_err(|e| format!("JPEG decoding of {camera}: {e}"))?;
    Ok(pixels)
}

/// The episode reader's image decoder: JPEG (or PNG) bytes to RGB8 pixels with their size.
pub fn decode_rgb8(data: &[u8]) -> Result<(u32, u32, Vec<u8>), image::ImageError> {
    let img = image::load_from_memory(data)?.to_rgb8();
    Ok((img.width(), img.height(), img.into_raw()))
}
