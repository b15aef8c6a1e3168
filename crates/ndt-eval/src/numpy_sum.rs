//! numpy's pairwise summation (`pairwise_sum` in `loops_utils.h`), so means match `np.mean` to
//! the last bit: blocks of up to 128 values summed with 8 accumulators combined as
//! `((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))`, longer arrays split in halves (rounded
//! down to a multiple of 8). Fewer than 8 values are summed in order.

/// Sum in numpy's order; generic over f32 (float32 arrays) and f64.
pub(crate) fn pairwise_sum<T>(a: &[T]) -> T
where
    T: Copy + std::ops::Add<Output = T> + Default,
{
    let n = a.len();
    if n < 8 {
        let mut res = T::default();
        for &x in a {
            res = res + x;
        }
        res
    } else if n <= 128 {
        let mut r = [a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]];
        let full = n - n % 8;
        let mut i = 8;
        while i < full {
            for j in 0..8 {
                r[j] = r[j] + a[i + j];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &x in &a[full..] {
            res = res + x;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise_sum(&a[..n2]) + pairwise_sum(&a[n2..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_and_large_sums_are_exact_for_integers() {
        let v: Vec<f64> = (1..=1000).map(f64::from).collect();
        assert_eq!(pairwise_sum(&v), 500500.0);
        assert_eq!(pairwise_sum(&v[..5]), 15.0);
        assert_eq!(pairwise_sum::<f64>(&[]), 0.0);
    }

    #[test]
    fn order_differs_from_a_sequential_sum() {
        // 1e8 + 8 ones in f32: sequential loses the ones, the 8 accumulators keep some.
        let mut v = vec![1e8f32];
        v.extend([1.0f32; 15]);
        let seq: f32 = v.iter().sum();
        assert_eq!(seq, 1e8);
        assert_eq!(pairwise_sum(&v), 1e8 + 8.0);
    }
}
