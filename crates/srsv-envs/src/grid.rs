//! A uniform spatial grid (compressed rows, rebuilt by counting sort).
//!
//! Neighbour, LiDAR and collision queries go through this grid so that the cost of a step grows
//! linearly with the number of agents at constant density; there is no all-pairs loop.
//!
//! Cell coordinates are *clamped* to the grid. Clamping is monotone and never increases the
//! distance between two cells, so a point outside the domain still finds every item it must
//! find (border cells collect the far-away ones, which a distance check then filters).

/// An axis-aligned box in the plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb2 {
    /// Lower corner.
    pub min: [f32; 2],
    /// Upper corner.
    pub max: [f32; 2],
}

impl Aabb2 {
    /// The box grown by `m` on every side.
    pub fn expanded(&self, m: f32) -> Self {
        Aabb2 { min: [self.min[0] - m, self.min[1] - m], max: [self.max[0] + m, self.max[1] + m] }
    }

    /// The smallest box holding both.
    pub fn union(&self, o: &Aabb2) -> Self {
        Aabb2 {
            min: [self.min[0].min(o.min[0]), self.min[1].min(o.min[1])],
            max: [self.max[0].max(o.max[0]), self.max[1].max(o.max[1])],
        }
    }
}

/// A uniform grid of square cells holding item indices.
#[derive(Clone, Debug)]
pub struct UniformGrid {
    origin: [f32; 2],
    inv_cell: f32,
    nx: usize,
    ny: usize,
    /// `starts[c]..starts[c + 1]` indexes `items` for cell `c`.
    starts: Vec<u32>,
    items: Vec<u32>,
}

impl UniformGrid {
    /// A grid over `domain` with square cells of side `cell` (at least one cell per axis).
    ///
    /// The number of cells per axis is capped at 4096, so a huge domain degrades speed, not memory.
    pub fn new(domain: Aabb2, cell: f32) -> Self {
        assert!(cell > 0.0 && cell.is_finite(), "grid cell size must be positive, got {cell}");
        let span = |a: f32, b: f32| (((b - a) / cell).ceil().max(1.0) as usize).min(4096);
        let nx = span(domain.min[0], domain.max[0]);
        let ny = span(domain.min[1], domain.max[1]);
        // With the cap, cells may be wider than asked: keep the mapping consistent with nx, ny.
        let cell_x = ((domain.max[0] - domain.min[0]) / nx as f32).max(cell);
        let cell_y = ((domain.max[1] - domain.min[1]) / ny as f32).max(cell);
        UniformGrid {
            origin: domain.min,
            inv_cell: 1.0 / cell_x.max(cell_y),
            nx,
            ny,
            starts: vec![0; nx * ny + 1],
            items: Vec::new(),
        }
    }

    /// Cells per axis.
    pub fn dims(&self) -> (usize, usize) {
        (self.nx, self.ny)
    }

    /// The (clamped) cell of a point.
    #[inline]
    pub fn cell_of(&self, p: [f32; 2]) -> (usize, usize) {
        let c = |v: f32, o: f32, n: usize| {
            let f = ((v - o) * self.inv_cell).floor();
            if f.is_nan() || f < 0.0 { 0 } else { (f as usize).min(n - 1) }
        };
        (c(p[0], self.origin[0], self.nx), c(p[1], self.origin[1], self.ny))
    }

    /// Items registered in cell `(cx, cy)`.
    #[inline]
    pub fn cell_items(&self, cx: usize, cy: usize) -> &[u32] {
        let c = cy * self.nx + cx;
        &self.items[self.starts[c] as usize..self.starts[c + 1] as usize]
    }

    /// Rebuilds the grid with one entry per point (item `i` = point `i`).
    pub fn rebuild_points(&mut self, points: impl ExactSizeIterator<Item = [f32; 2]> + Clone) {
        let n_cells = self.nx * self.ny;
        self.starts.iter_mut().for_each(|s| *s = 0);
        for p in points.clone() {
            let (cx, cy) = self.cell_of(p);
            self.starts[cy * self.nx + cx + 1] += 1;
        }
        for c in 0..n_cells {
            self.starts[c + 1] += self.starts[c];
        }
        self.items.clear();
        self.items.resize(points.len(), 0);
        // Fill using a moving cursor per cell (the starts of the next cell, shifted back after).
        let mut cursor: Vec<u32> = self.starts[..n_cells].to_vec();
        for (i, p) in points.enumerate() {
            let (cx, cy) = self.cell_of(p);
            let c = cy * self.nx + cx;
            self.items[cursor[c] as usize] = i as u32;
            cursor[c] += 1;
        }
    }

    /// Rebuilds the grid registering item `i` in every cell its box overlaps.
    pub fn rebuild_boxes(&mut self, boxes: &[Aabb2]) {
        let n_cells = self.nx * self.ny;
        self.starts.iter_mut().for_each(|s| *s = 0);
        let ranges: Vec<_> = boxes.iter().map(|b| (self.cell_of(b.min), self.cell_of(b.max))).collect();
        for &((x0, y0), (x1, y1)) in &ranges {
            for cy in y0..=y1 {
                for cx in x0..=x1 {
                    self.starts[cy * self.nx + cx + 1] += 1;
                }
            }
        }
        for c in 0..n_cells {
            self.starts[c + 1] += self.starts[c];
        }
        self.items.clear();
        self.items.resize(self.starts[n_cells] as usize, 0);
        let mut cursor: Vec<u32> = self.starts[..n_cells].to_vec();
        for (i, &((x0, y0), (x1, y1))) in ranges.iter().enumerate() {
            for cy in y0..=y1 {
                for cx in x0..=x1 {
                    let c = cy * self.nx + cx;
                    self.items[cursor[c] as usize] = i as u32;
                    cursor[c] += 1;
                }
            }
        }
    }

    /// Calls `f` for every item in the 3x3 block of cells around `p`'s cell.
    ///
    /// For a point grid with cells at least as large as the query radius, this visits every
    /// point within that radius of `p` (and some farther ones: filter by distance).
    #[inline]
    pub fn for_each_near(&self, p: [f32; 2], mut f: impl FnMut(u32)) {
        let (cx, cy) = self.cell_of(p);
        let (x0, x1) = (cx.saturating_sub(1), (cx + 1).min(self.nx - 1));
        let (y0, y1) = (cy.saturating_sub(1), (cy + 1).min(self.ny - 1));
        for y in y0..=y1 {
            let row = y * self.nx;
            let (a, b) = (self.starts[row + x0] as usize, self.starts[row + x1 + 1] as usize);
            // Cells of one row are contiguous in `items`.
            for &i in &self.items[a..b] {
                f(i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dom(l: f32) -> Aabb2 {
        Aabb2 { min: [0.0, 0.0], max: [l, l] }
    }

    #[test]
    fn points_land_in_their_cells_and_clamp_outside() {
        let mut g = UniformGrid::new(dom(2.0), 0.5);
        assert_eq!(g.dims(), (4, 4));
        let pts = [[0.1, 0.1], [1.9, 0.2], [-3.0, 5.0], [0.6, 0.6]];
        g.rebuild_points(pts.iter().copied());
        assert_eq!(g.cell_items(0, 0), &[0]);
        assert_eq!(g.cell_items(3, 0), &[1]);
        assert_eq!(g.cell_items(0, 3), &[2]);
        assert_eq!(g.cell_items(1, 1), &[3]);
        let mut seen = vec![];
        g.for_each_near([0.2, 0.2], |i| seen.push(i));
        seen.sort();
        assert_eq!(seen, vec![0, 3]);
    }

    #[test]
    fn boxes_are_registered_in_every_overlapped_cell() {
        let mut g = UniformGrid::new(dom(2.0), 0.5);
        g.rebuild_boxes(&[Aabb2 { min: [0.4, 0.4], max: [1.1, 0.6] }]);
        for (cx, cy) in [(0, 0), (1, 0), (2, 0), (0, 1), (1, 1), (2, 1)] {
            assert_eq!(g.cell_items(cx, cy), &[0], "cell {cx},{cy}");
        }
        assert!(g.cell_items(3, 0).is_empty());
        assert!(g.cell_items(0, 2).is_empty());
    }

    #[test]
    fn nan_points_do_not_panic() {
        let mut g = UniformGrid::new(dom(1.0), 0.5);
        g.rebuild_points([[f32::NAN, 0.2]].into_iter());
        assert_eq!(g.cell_items(0, 0), &[0]);
    }
}
