//! The physical yardstick for the solver's speed: one streaming pass over every sample
//! of the stack (a sum), organised like the solve (rows in parallel, every frame's row
//! read in turn), so the ratio solve / stream says how far the solver is from memory speed.

use rayon::prelude::*;

use crate::stack::Stack;

/// Sum of every sample of every frame. Lane-wise u32 accumulators per row segment keep
/// the loop vectorised; a row segment of 16-bit samples cannot overflow them.
pub fn sum_all(stack: &Stack) -> u64 {
    let w = stack.width;
    (0..stack.height)
        .into_par_iter()
        .map(|row| {
            let mut total = 0u64;
            for f in &stack.frames {
                let ch = f.image.channels;
                let s = &f.image.data[row * w * ch..(row + 1) * w * ch];
                let mut acc = [0u32; 16];
                let mut chunks = s.chunks_exact(16);
                for c in &mut chunks {
                    for l in 0..16 {
                        acc[l] += u32::from(c[l]);
                    }
                }
                total += acc.iter().map(|&v| u64::from(v)).sum::<u64>();
                total += chunks.remainder().iter().map(|&v| u64::from(v)).sum::<u64>();
            }
            total
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use crate::ps::stream::*;
    use crate::stack::{Frame, FrameKind, FrameMeta, Image16};

    #[test]
    fn sums_every_sample() {
        let mut img = Image16::new(37, 5, 3);
        for (k, v) in img.data.iter_mut().enumerate() {
            *v = (k % 1000) as u16;
        }
        let expect: u64 = img.data.iter().map(|&v| u64::from(v)).sum::<u64>() * 2;
        let meta = FrameMeta {
            file: "a".into(),
            kind: FrameKind::Light,
            light_id: None,
            exposure_us: 0,
            timestamp_us: 0,
        };
        let f = Frame { meta, image: img };
        let s = Stack::new(vec![f.clone(), f], 65535).unwrap();
        assert_eq!(sum_all(&s), expect);
    }
}
