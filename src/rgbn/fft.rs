//! 2-D FFT over row-major complex buffers (rows, then columns through a transpose), with
//! rayon over rows. Used by Frankot–Chellappa integration and the discontinuity-shadow
//! convolution.

use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::{FftNum, FftPlanner};

/// In-place 2-D FFT of `data` (`width × height`, row-major). The inverse is unnormalised,
/// like rustfft's: divide by `width * height` to undo a forward transform.
pub fn fft2<T: FftNum + Default>(data: &mut [Complex<T>], width: usize, height: usize, inverse: bool) {
    let mut planner = FftPlanner::<T>::new();
    let (row_fft, col_fft) = if inverse {
        (planner.plan_fft_inverse(width), planner.plan_fft_inverse(height))
    } else {
        (planner.plan_fft_forward(width), planner.plan_fft_forward(height))
    };
    let run = |buf: &mut [Complex<T>], len: usize, fft: &std::sync::Arc<dyn rustfft::Fft<T>>| {
        buf.par_chunks_mut(len * 16).for_each(|rows| {
            let mut scratch = vec![Complex::<T>::default(); fft.get_inplace_scratch_len()];
            for row in rows.chunks_mut(len) {
                fft.process_with_scratch(row, &mut scratch);
            }
        });
    };
    run(data, width, &row_fft);
    let mut t = transpose(data, width, height);
    run(&mut t, height, &col_fft);
    let back = transpose(&t, height, width);
    data.copy_from_slice(&back);
}

fn transpose<T: FftNum + Default>(data: &[Complex<T>], width: usize, height: usize) -> Vec<Complex<T>> {
    let mut out = Vec::new();
    super::plane::transpose_cells(data, width, height, &mut out);
    out
}

/// The smallest size ≥ `n` whose only prime factors are 2, 3 and 5 (fast for rustfft).
pub fn good_size(n: usize) -> usize {
    let mut m = n.max(1);
    loop {
        let mut k = m;
        for p in [2, 3, 5] {
            while k.is_multiple_of(p) {
                k /= p;
            }
        }
        if k == 1 {
            return m;
        }
        m += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rustfft::num_complex::Complex32;

    #[test]
    fn forward_then_inverse_is_identity() {
        let (w, h) = (12, 10);
        let orig: Vec<Complex32> = (0..w * h)
            .map(|i| Complex32::new((i as f32 * 0.37).sin(), 0.0))
            .collect();
        let mut d = orig.clone();
        fft2(&mut d, w, h, false);
        fft2(&mut d, w, h, true);
        for (a, b) in d.iter().zip(&orig) {
            assert!((a / (w * h) as f32 - b).norm() < 1e-5);
        }
        assert_eq!(good_size(97), 100);
        assert_eq!(good_size(2049), 2160);
    }
}
