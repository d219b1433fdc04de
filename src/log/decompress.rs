//! The chunk decompressors kanodo's readers register: zstd (what kanodo
//! writes) through libzstd, and lz4 (what ROS 2 and Foxglove tools may write)
//! through the pure-Rust `lz4_flex`. mcap is built without its own `zstd` and
//! `lz4` features: the first turns on zstd's default features (libzstd's
//! legacy formats and dictionary builder, which no MCAP needs, a third of the
//! C a fresh build compiles), the second builds the C liblz4 (lz4-sys).

use mcap::sans_io::decompressor::{DecompressResult, Decompressor};
use mcap::{McapError, McapResult};
use std::io::Read as _;
use zstd::zstd_safe::{get_error_name, DStream, InBuffer, OutBuffer, ResetDirective};

fn error(message: impl Into<String>) -> McapError {
    McapError::DecompressionError(message.into())
}

/// `"zstd"` chunks, streamed through one libzstd decoding context, created
/// on the first chunk and reset after each (what mcap 0.26's built-in
/// decoder does).
#[derive(Default)]
pub(super) struct ZstdChunks {
    stream: Option<DStream<'static>>,
    need: usize,
}

impl Decompressor for ZstdChunks {
    fn next_read_size(&self) -> usize {
        self.need
    }

    fn decompress(&mut self, src: &[u8], dst: &mut [u8]) -> McapResult<DecompressResult> {
        let stream = match &mut self.stream {
            Some(stream) => stream,
            None => {
                let mut stream = DStream::create();
                stream.init().map_err(|code| error(get_error_name(code)))?;
                self.stream.insert(stream)
            }
        };
        let mut input = InBuffer::around(src);
        let mut output = OutBuffer::around(dst);
        self.need =
            stream.decompress_stream(&mut output, &mut input).map_err(|code| error(get_error_name(code)))?;
        Ok(DecompressResult { consumed: input.pos, wrote: output.pos() })
    }

    fn reset(&mut self) -> McapResult<()> {
        self.need = 0;
        if let Some(stream) = &mut self.stream {
            stream.reset(ResetDirective::SessionOnly).map_err(|code| error(get_error_name(code)))?;
        }
        Ok(())
    }

    fn name(&self) -> &'static str {
        "zstd"
    }
}

const LZ4_FRAME_MAGIC: u32 = 0x184D_2204;
/// Skippable frames (any format's) have magics 0x184D2A50 to 0x184D2A5F.
const SKIPPABLE_MAGIC_MASK: u32 = 0xFFFF_FFF0;
const SKIPPABLE_MAGIC: u32 = 0x184D_2A50;

/// `"lz4"` chunks: lz4 frames (the format of liblz4's `LZ4F_*` API, which
/// other writers use), decoded whole. `lz4_flex` decodes from a reader, not
/// from pieces pushed to it, so the compressed bytes are buffered until a
/// whole frame is in, then that frame is decoded and handed out. A chunk is
/// one frame in practice; a chunk of several, or with skippable frames, reads
/// the same.
#[derive(Default)]
pub(super) struct Lz4Chunks {
    /// Compressed bytes not yet decoded, starting at a frame boundary.
    input: Vec<u8>,
    /// The last decoded frame, handed out from `handed`.
    output: Vec<u8>,
    handed: usize,
}

impl Lz4Chunks {
    /// The length of the frame at the start of `input`, once all of it is
    /// there; the bytes still missing otherwise (0 when not yet known).
    fn frame_length(input: &[u8]) -> McapResult<Result<usize, usize>> {
        let u32_at =
            |at: usize| input.get(at..at + 4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")));
        let Some(magic) = u32_at(0) else { return Ok(Err(0)) };
        if magic & SKIPPABLE_MAGIC_MASK == SKIPPABLE_MAGIC {
            let Some(size) = u32_at(4) else { return Ok(Err(0)) };
            return Ok(complete(input, 8 + size as usize));
        }
        if magic != LZ4_FRAME_MAGIC {
            return Err(error(format!("not an lz4 frame (magic number {magic:#010x})")));
        }
        let Some(&flags) = input.get(4) else { return Ok(Err(0)) };
        // The FLG byte: content size (8 bytes) and dictionary id (4) follow
        // BD when set; each block has a 4-byte checksum, the frame one at the end.
        let mut at = 4 + 2 + 8 * usize::from(flags & 0x08 != 0) + 4 * usize::from(flags & 0x01 != 0) + 1;
        let block_checksum = 4 * usize::from(flags & 0x10 != 0);
        loop {
            let Some(size) = u32_at(at) else { return Ok(Err(0)) };
            at += 4;
            if size == 0 {
                return Ok(complete(input, at + 4 * usize::from(flags & 0x04 != 0)));
            }
            // The high bit marks a block stored uncompressed.
            at += (size & 0x7FFF_FFFF) as usize + block_checksum;
        }
    }
}

/// `Ok(length)` when `input` holds `length` bytes, else how many are missing.
fn complete(input: &[u8], length: usize) -> Result<usize, usize> {
    if input.len() >= length {
        Ok(length)
    } else {
        Err(length - input.len())
    }
}

impl Decompressor for Lz4Chunks {
    fn next_read_size(&self) -> usize {
        match Self::frame_length(&self.input) {
            Ok(Err(missing)) => missing,
            _ => 0,
        }
    }

    fn decompress(&mut self, src: &[u8], dst: &mut [u8]) -> McapResult<DecompressResult> {
        let mut consumed = 0;
        while self.handed == self.output.len() {
            let length = match Self::frame_length(&self.input)? {
                Ok(length) => length,
                Err(_) if consumed == 0 && !src.is_empty() => {
                    self.input.extend_from_slice(src);
                    consumed = src.len();
                    continue;
                }
                Err(_) => return Ok(DecompressResult { consumed, wrote: 0 }),
            };
            let rest = self.input.split_off(length);
            let frame = std::mem::replace(&mut self.input, rest);
            self.output.clear();
            self.handed = 0;
            if u32::from_le_bytes(frame[..4].try_into().expect("4 bytes")) & SKIPPABLE_MAGIC_MASK
                != SKIPPABLE_MAGIC
            {
                lz4_flex::frame::FrameDecoder::new(frame.as_slice())
                    .read_to_end(&mut self.output)
                    .map_err(|e| error(format!("lz4: {e}")))?;
            }
        }
        let wrote = dst.len().min(self.output.len() - self.handed);
        dst[..wrote].copy_from_slice(&self.output[self.handed..self.handed + wrote]);
        self.handed += wrote;
        Ok(DecompressResult { consumed, wrote })
    }

    fn reset(&mut self) -> McapResult<()> {
        self.input.clear();
        self.output.clear();
        self.handed = 0;
        Ok(())
    }

    fn name(&self) -> &'static str {
        "lz4"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write as _;

    /// Feeds `src` in pieces of `step` bytes into dst windows of `window`
    /// bytes, as the linear reader does, until `expected_len` bytes are out.
    fn drip(
        decompressor: &mut impl Decompressor,
        src: &[u8],
        step: usize,
        window: usize,
        expected_len: usize,
    ) -> Vec<u8> {
        let (mut out, mut at) = (Vec::new(), 0);
        while out.len() < expected_len {
            let end = (at + step.max(decompressor.next_read_size())).min(src.len());
            let mut dst = vec![0; window.min(expected_len - out.len())];
            let result = decompressor.decompress(&src[at..end], &mut dst).unwrap();
            assert!(result.consumed + result.wrote > 0, "no progress at {at} of {}", src.len());
            at += result.consumed;
            out.extend_from_slice(&dst[..result.wrote]);
        }
        out
    }

    fn records(len: usize) -> Vec<u8> {
        (0..len).map(|i| (i % 251) as u8 ^ (i / 1000) as u8).collect()
    }

    fn lz4_frame(data: &[u8], block_mode: lz4_flex::frame::BlockMode) -> Vec<u8> {
        let mut info = lz4_flex::frame::FrameInfo::new();
        info.block_mode = block_mode;
        info.block_checksums = true;
        info.content_checksum = true;
        info.content_size = Some(data.len() as u64);
        let mut encoder = lz4_flex::frame::FrameEncoder::with_frame_info(info, Vec::new());
        encoder.write_all(data).unwrap();
        encoder.finish().unwrap()
    }

    #[test]
    fn lz4_frames_decode_whole_or_in_pieces_across_frames_and_skippable_frames() {
        // Linked blocks (liblz4's default) of 64 KiB, checksums on: a frame
        // of 200 kB, a skippable frame, then a frame of independent blocks.
        let (first, second) = (records(200_000), records(70_000));
        let mut src = lz4_frame(&first, lz4_flex::frame::BlockMode::Linked);
        src.extend_from_slice(&(SKIPPABLE_MAGIC | 7).to_le_bytes());
        src.extend_from_slice(&3u32.to_le_bytes());
        src.extend_from_slice(b"abc");
        src.extend_from_slice(&lz4_frame(&second, lz4_flex::frame::BlockMode::Independent));
        let expected = [first, second].concat();
        let mut decompressor = Lz4Chunks::default();
        for (step, window) in [(src.len(), expected.len()), (7, 3), (1000, 1 << 16), (1, 1 << 20)] {
            assert_eq!(
                drip(&mut decompressor, &src, step, window, expected.len()),
                expected,
                "{step} {window}"
            );
            decompressor.reset().unwrap();
        }
    }

    #[test]
    fn a_truncated_or_foreign_lz4_chunk_is_an_error_not_a_hang() {
        let frame = lz4_frame(&records(1000), lz4_flex::frame::BlockMode::Linked);
        let mut decompressor = Lz4Chunks::default();
        let mut dst = vec![0; 1000];
        let result = decompressor.decompress(&frame[..frame.len() - 1], &mut dst).unwrap();
        assert_eq!((result.consumed, result.wrote), (frame.len() - 1, 0));
        // No more input: no progress, which the readers report.
        let result = decompressor.decompress(&[], &mut dst).unwrap();
        assert_eq!((result.consumed, result.wrote), (0, 0));
        assert!(decompressor.next_read_size() == 1);
        decompressor.reset().unwrap();
        let zstd = zstd::bulk::compress(&records(1000), 0).unwrap();
        let error = decompressor.decompress(&zstd, &mut dst).unwrap_err();
        assert!(error.to_string().contains("not an lz4 frame"), "{error}");
    }

    #[test]
    fn zstd_chunks_decode_whole_or_in_pieces() {
        let data = records(300_000);
        let src = zstd::bulk::compress(&data, 3).unwrap();
        let mut decompressor = ZstdChunks::default();
        for (step, window) in [(src.len(), data.len()), (7, 3), (1, 1 << 20)] {
            assert_eq!(drip(&mut decompressor, &src, step, window, data.len()), data, "{step} {window}");
            decompressor.reset().unwrap();
        }
    }

    /// `.cargo/config.toml` builds libzstd (zstd-sys 2.2.0+zstd.1.6.0)
    /// without the block compressors of levels 5 to 22, which libzstd then
    /// cascades down to the best strategy built in. Every level must still
    /// write frames that decode, and no level may compress worse than
    /// kanodo's own (the default, 3), whose dfast strategy is kept.
    #[test]
    fn every_zstd_level_still_compresses_with_the_high_level_strategies_left_out() {
        let data = records(300_000);
        let default = zstd::bulk::compress(&data, 0).unwrap();
        assert_eq!(default, zstd::bulk::compress(&data, 3).unwrap());
        let mut decompressor = ZstdChunks::default();
        for level in 1..=22 {
            let src = zstd::bulk::compress(&data, level).unwrap();
            assert_eq!(
                drip(&mut decompressor, &src, src.len(), data.len(), data.len()),
                data,
                "level {level}"
            );
            decompressor.reset().unwrap();
            if level > 3 {
                assert!(src.len() <= default.len(), "level {level}: {} > {} bytes", src.len(), default.len());
            }
        }
    }
}
