//! Cell keys and the sorts that group points by them: counting and LSD radix sorts over u64 keys, and the
//! packing of cell coordinates into one key.

// ---------------------------------------------------------------------------------------------------------
// Sorting and keys

/// Stable LSD radix sort of `keys` on their low `bits` bits; returns the permutation (indices into `keys`)
/// and the sorted keys.
pub(super) fn radix_sort(keys: &[u64], bits: u32) -> (Vec<u32>, Vec<u64>) {
    const RADIX: u32 = 11;
    const BUCKETS: usize = 1 << RADIX;
    let n = keys.len();
    let passes = bits.div_ceil(RADIX).max(1) as usize;
    // All histograms in one read of the keys.
    let mut hist = vec![[0u32; BUCKETS]; passes];
    for &k in keys {
        for (p, h) in hist.iter_mut().enumerate() {
            h[((k >> (p as u32 * RADIX)) as usize) & (BUCKETS - 1)] += 1;
        }
    }
    let mut order: Vec<u32> = (0..n as u32).collect();
    let mut cur_keys = keys.to_vec();
    let mut tmp_order = vec![0u32; n];
    let mut tmp_keys = vec![0u64; n];
    for (p, h) in hist.iter_mut().enumerate() {
        if h.iter().any(|&c| c as usize == n) {
            continue; // every key has the same digit here
        }
        let mut sum = 0u32;
        for c in h.iter_mut() {
            let v = *c;
            *c = sum;
            sum += v;
        }
        let shift = p as u32 * RADIX;
        for i in 0..n {
            let k = cur_keys[i];
            let b = ((k >> shift) as usize) & (BUCKETS - 1);
            let dst = h[b] as usize;
            h[b] += 1;
            tmp_keys[dst] = k;
            tmp_order[dst] = order[i];
        }
        std::mem::swap(&mut cur_keys, &mut tmp_keys);
        std::mem::swap(&mut order, &mut tmp_order);
    }
    (order, cur_keys)
}

/// Groups the indices of `keys` by key, skipping keys equal to `u64::MAX`, for keys up to `max_key`: returns
/// the indices in key order (by index within a key) and where each key's run starts (`runs + 1` entries).
/// A counting sort when the key range is small, a radix sort otherwise.
pub(super) fn sorted_runs(keys: &[u64], max_key: u64) -> (Vec<u32>, Vec<usize>) {
    let n = keys.len();
    if max_key < (4 * n as u64).max(1 << 16) {
        let mut pos = vec![0u32; max_key as usize + 1];
        for &k in keys.iter().filter(|&&k| k != u64::MAX) {
            pos[k as usize] += 1;
        }
        let mut starts = Vec::new();
        let mut sum = 0u32;
        for c in pos.iter_mut() {
            let v = *c;
            if v > 0 {
                starts.push(sum as usize);
            }
            *c = sum;
            sum += v;
        }
        starts.push(sum as usize);
        let mut order = vec![0u32; sum as usize];
        for (i, &k) in keys.iter().enumerate() {
            if k != u64::MAX {
                let p = &mut pos[k as usize];
                order[*p as usize] = i as u32;
                *p += 1;
            }
        }
        (order, starts)
    } else {
        let valid: Vec<u32> = (0..n as u32).filter(|&i| keys[i as usize] != u64::MAX).collect();
        let vk: Vec<u64> = valid.iter().map(|&i| keys[i as usize]).collect();
        let (o, sorted) = radix_sort(&vk, bits_for(max_key));
        let mut starts: Vec<usize> = (0..sorted.len()).filter(|&s| s == 0 || sorted[s] != sorted[s - 1]).collect();
        starts.push(sorted.len());
        (o.into_iter().map(|o| valid[o as usize]).collect(), starts)
    }
}

/// Smallest number of bits that holds `v`.
pub(super) fn bits_for(v: u64) -> u32 {
    64 - v.leading_zeros()
}

/// Maps points to 3-D cell keys of side `h`: coordinates relative to `min`, shifted by one so that every
/// neighbour of an occupied cell has a key too, packed x | y | z with z in the low bits.
#[derive(Clone, Copy, Debug)]
pub(super) struct KeySpace {
    min: [f64; 3],
    inv_h: f64,
    bits: [u32; 3],
    /// No axis is clamped. Then, for two key spaces with the same `min` whose cell sides differ by a power of
    /// two, every cell of the finer one lies inside one cell of the coarser one: the products with the
    /// inverse sides differ by an exact power-of-two scaling, and truncation commutes with it.
    pub(super) exact: bool,
}

/// At most 21 bits per axis (63 in all); coordinates beyond are clamped, which merges far cells (more
/// candidate pairs to test) but never separates neighbours: clamping does not increase index differences.
pub(super) const MAX_AXIS_BITS: u32 = 21;

impl KeySpace {
    pub(super) fn new(min: [f32; 3], max: [f32; 3], h: f64) -> KeySpace {
        let inv_h = 1.0 / h;
        let mut bits = [0; 3];
        let mut exact = true;
        for a in 0..3 {
            let cells = ((max[a] as f64 - min[a] as f64) * inv_h).floor();
            let w =
                if cells.is_finite() && cells < (1u64 << MAX_AXIS_BITS) as f64 { cells as u64 + 3 } else { u64::MAX };
            exact &= bits_for(w) <= MAX_AXIS_BITS;
            bits[a] = bits_for(w).clamp(2, MAX_AXIS_BITS);
        }
        KeySpace { min: min.map(|v| v as f64), inv_h, bits, exact }
    }

    pub(super) fn total_bits(&self) -> u32 {
        self.bits.iter().sum()
    }

    /// Cell coordinate of `v` (>= the minimum, so truncation is floor; `as` saturates), shifted by one.
    #[inline]
    pub(super) fn coord(&self, v: f32, a: usize) -> u64 {
        let c = ((v as f64 - self.min[a]) * self.inv_h).max(0.0) as u64;
        (c + 1).min((1u64 << self.bits[a]) - 2)
    }

    #[inline]
    pub(super) fn key(&self, p: [f32; 3]) -> u64 {
        (self.coord(p[0], 0) << (self.bits[1] + self.bits[2]))
            | (self.coord(p[1], 1) << self.bits[2])
            | self.coord(p[2], 2)
    }

    /// Key step of +1 cell in x and in y (+1 in z is 1).
    pub(super) fn steps(&self) -> (u64, u64) {
        (1 << (self.bits[1] + self.bits[2]), 1 << self.bits[2])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn radix_sort_is_stable_and_runs_group_keys() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for bits in [1, 11, 23, 40, 63] {
            let keys: Vec<u64> =
                (0..5000).map(|_| rng.random::<u64>() >> (64 - bits) >> rng.random_range(0..2)).collect();
            let mut want: Vec<u32> = (0..keys.len() as u32).collect();
            want.sort_by_key(|&i| keys[i as usize]);
            let (order, sorted) = radix_sort(&keys, bits);
            assert_eq!(order, want, "{bits} bits");
            assert!(sorted.iter().zip(&order).all(|(&k, &o)| k == keys[o as usize]));
            // The same grouping by counting sort (small keys) and by radix sort (large).
            let small: Vec<u64> =
                (0..5000).map(|_| if rng.random_bool(0.1) { u64::MAX } else { rng.random_range(0..5000) }).collect();
            let (o1, s1) = sorted_runs(&small, 4999);
            let big: Vec<u64> = small.iter().map(|&k| if k == u64::MAX { k } else { k << 40 }).collect();
            let (o2, s2) = sorted_runs(&big, 4999 << 40);
            assert_eq!((&o1, &s1), (&o2, &s2));
            assert!(
                o1.len() < keys.len()
                    && s1.len() > 100
                    && o1.windows(2).all(|w| small[w[0] as usize] <= small[w[1] as usize])
            );
        }
    }
}
