/*
 * woa_scr: an SCR-protocol robot module for TORCS 1.3.7 (woa-jax project).
 * Copyright (C) 2026 the woa-jax authors. GPL-2.0-or-later, see COPYING.
 *
 * rangefinder.h: distance along a ray to the first edge of the main track.
 *
 * At track load the two borders of the main track are sampled into short straight edges
 * (<= 2 m, and short enough on curves that the chord error stays below 1 cm), stored in a
 * uniform grid; a ray walks the grid cells it crosses (Amanatides-Woo) and returns the
 * nearest crossing with a border. Edges farther than 2*range+50 m along the track from the
 * car are ignored, so a track that passes over itself is not seen through the bridge.
 */
#ifndef WOA_SCR_RANGEFINDER_H
#define WOA_SCR_RANGEFINDER_H

#include <stddef.h>

#include <vector>

struct BorderEdge {
    float x0, y0, x1, y1;
    float s;  /* distance from the start line of the edge's midpoint, m */
};

class BorderGrid {
public:
    void build(const std::vector<BorderEdge> &edges, double track_length, double cell);
    /* Distance (m) along the ray from (px, py) with unit direction (dx, dy) to the first
     * border, capped at range. s_car: the car's distance from the start line. */
    double cast(double px, double py, double dx, double dy, double range, double s_car) const;
    size_t n_edges() const { return edges_.size(); }

private:
    std::vector<BorderEdge> edges_;
    std::vector<int> start_, items_;
    double ox_ = 0, oy_ = 0, cell_ = 4.0, length_ = 1.0;
    int nx_ = 0, ny_ = 0;
    double hit_in_cell(int cx, int cy, double px, double py, double dx, double dy, double best,
                       double s_car, double s_window) const;
};

#endif
