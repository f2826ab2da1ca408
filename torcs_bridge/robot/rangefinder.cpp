/*
 * woa_scr: an SCR-protocol robot module for TORCS 1.3.7 (woa-jax project).
 * Copyright (C) 2026 the woa-jax authors. GPL-2.0-or-later, see COPYING.
 *
 * rangefinder.cpp: grid of border edges and ray casting (see rangefinder.h).
 */
#include "rangefinder.h"

#include <math.h>

#include <algorithm>

void BorderGrid::build(const std::vector<BorderEdge> &edges, double track_length, double cell)
{
    edges_ = edges;
    cell_ = cell;
    length_ = track_length > 1.0 ? track_length : 1.0;
    double xmin = 1e30, ymin = 1e30, xmax = -1e30, ymax = -1e30;
    for (const BorderEdge &e : edges_) {
        xmin = std::min(xmin, (double)std::min(e.x0, e.x1));
        ymin = std::min(ymin, (double)std::min(e.y0, e.y1));
        xmax = std::max(xmax, (double)std::max(e.x0, e.x1));
        ymax = std::max(ymax, (double)std::max(e.y0, e.y1));
    }
    if (edges_.empty()) {
        xmin = ymin = 0.0;
        xmax = ymax = 1.0;
    }
    ox_ = xmin - cell_;
    oy_ = ymin - cell_;
    nx_ = (int)((xmax - ox_) / cell_) + 2;
    ny_ = (int)((ymax - oy_) / cell_) + 2;
    std::vector<int> count((size_t)nx_ * ny_ + 1, 0);
    auto cells_of = [&](const BorderEdge &e, int &cx0, int &cx1, int &cy0, int &cy1) {
        cx0 = (int)floor((std::min(e.x0, e.x1) - ox_) / cell_);
        cx1 = (int)floor((std::max(e.x0, e.x1) - ox_) / cell_);
        cy0 = (int)floor((std::min(e.y0, e.y1) - oy_) / cell_);
        cy1 = (int)floor((std::max(e.y0, e.y1) - oy_) / cell_);
    };
    for (const BorderEdge &e : edges_) {
        int cx0, cx1, cy0, cy1;
        cells_of(e, cx0, cx1, cy0, cy1);
        for (int cy = cy0; cy <= cy1; cy++)
            for (int cx = cx0; cx <= cx1; cx++) count[(size_t)cy * nx_ + cx + 1]++;
    }
    for (size_t k = 1; k < count.size(); k++) count[k] += count[k - 1];
    start_ = count;
    items_.assign(start_.back(), 0);
    std::vector<int> fill(start_.begin(), start_.end() - 1);
    for (size_t idx = 0; idx < edges_.size(); idx++) {
        int cx0, cx1, cy0, cy1;
        cells_of(edges_[idx], cx0, cx1, cy0, cy1);
        for (int cy = cy0; cy <= cy1; cy++)
            for (int cx = cx0; cx <= cx1; cx++) items_[fill[(size_t)cy * nx_ + cx]++] = (int)idx;
    }
}

double BorderGrid::hit_in_cell(int cx, int cy, double px, double py, double dx, double dy,
                               double best, double s_car, double s_window) const
{
    size_t c = (size_t)cy * nx_ + cx;
    for (int k = start_[c]; k < start_[c + 1]; k++) {
        const BorderEdge &e = edges_[items_[k]];
        double ds = fabs(e.s - s_car);
        ds = std::min(ds, length_ - ds);
        if (ds > s_window) continue;
        double ex = e.x1 - e.x0, ey = e.y1 - e.y0;
        double denom = dx * ey - dy * ex;
        if (fabs(denom) < 1e-12) continue;
        double wx = e.x0 - px, wy = e.y0 - py;
        double t = (wx * ey - wy * ex) / denom;
        double u = (wx * dy - wy * dx) / denom;
        if (t >= 0.0 && t < best && u >= 0.0 && u <= 1.0) best = t;
    }
    return best;
}

double BorderGrid::cast(double px, double py, double dx, double dy, double range,
                        double s_car) const
{
    double gx = (px - ox_) / cell_, gy = (py - oy_) / cell_;
    int ix = (int)floor(gx), iy = (int)floor(gy);
    int step_x = dx > 0 ? 1 : -1, step_y = dy > 0 ? 1 : -1;
    const double inf = 1e30;
    double t_max_x = fabs(dx) < 1e-12 ? inf : ((ix + (dx > 0 ? 1 : 0)) - gx) * cell_ / dx;
    double t_max_y = fabs(dy) < 1e-12 ? inf : ((iy + (dy > 0 ? 1 : 0)) - gy) * cell_ / dy;
    double t_dx = fabs(dx) < 1e-12 ? inf : cell_ / fabs(dx);
    double t_dy = fabs(dy) < 1e-12 ? inf : cell_ / fabs(dy);
    double best = range;
    double s_window = 2.0 * range + 50.0;
    for (;;) {
        if (ix >= 0 && iy >= 0 && ix < nx_ && iy < ny_)
            best = hit_in_cell(ix, iy, px, py, dx, dy, best, s_car, s_window);
        double t_exit = std::min(t_max_x, t_max_y);
        if (best <= t_exit || t_exit >= range) break;
        if (t_max_x < t_max_y) {
            t_max_x += t_dx;
            ix += step_x;
        } else {
            t_max_y += t_dy;
            iy += step_y;
        }
    }
    return best;
}
