//! JPEG encoding of colour images: the one encoder behind the episode files'
//! `foxglove.CompressedImage` messages and the Rerun stream's camera images.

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
