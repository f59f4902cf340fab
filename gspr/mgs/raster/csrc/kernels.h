// Entry points of the compiled MGS kernels (bound to Python in bindings.cpp).
#pragma once

#include <ATen/ATen.h>
#include <ATen/Parallel.h>

#include <vector>

std::vector<at::Tensor> rasterize_forward(at::Tensor means, at::Tensor quats, at::Tensor scales, at::Tensor opacities,
                                          at::Tensor colors, at::Tensor viewmat, at::Tensor K, int64_t width,
                                          int64_t height, at::Tensor background, int64_t tile, double near,
                                          double eps2d, double alpha_min, double alpha_max, double t_min,
                                          double sigma_extent, double jacobian_margin);

std::vector<at::Tensor> rasterize_backward(at::Tensor means, at::Tensor quats, at::Tensor scales,
                                           at::Tensor opacities, at::Tensor colors, at::Tensor viewmat, at::Tensor K,
                                           int64_t width, int64_t height, at::Tensor background, int64_t tile,
                                           double near, double eps2d, double alpha_min, double alpha_max,
                                           double t_min, double sigma_extent, double jacobian_margin, at::Tensor fg,
                                           at::Tensor trans, at::Tensor splats, at::Tensor rects,
                                           at::Tensor tile_offsets, at::Tensor tile_ids, at::Tensor grad_image,
                                           at::Tensor grad_alpha);

std::vector<at::Tensor> photometric_loss(at::Tensor render, at::Tensor target, at::Tensor window,
                                         double lambda_dssim);
