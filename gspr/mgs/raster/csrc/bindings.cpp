// Python bindings of the compiled MGS kernels.
#include <torch/extension.h>

#include "kernels.h"

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("rasterize_forward", &rasterize_forward, "3D Gaussian rasterisation, forward (CPU)");
  m.def("rasterize_backward", &rasterize_backward, "3D Gaussian rasterisation, backward (CPU)");
  m.def("photometric_loss", &photometric_loss, "(1 - lambda) L1 + lambda (1 - SSIM) and its gradient (CPU)");
}
