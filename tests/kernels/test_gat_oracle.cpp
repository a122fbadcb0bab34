// Fused GAT (every SIMD level) == the GraphBLAS formulation, forward and backward.
#include "kernels/gat_graphblas.h"

#include "core/cpu.h"
#include "graph_util.h"
#include "kernel_test_util.h"

namespace matgat::test {
namespace {

TEST(GatOracle, FusedEqualsGraphBlas) {
  const TestGraph g = random_graph(45, {0, 1, 2, 27, 9}, 501);  // includes empty rows
  GatGraphBlas oracle(g.view());
  std::vector<SimdLevel> levels = simd_levels();
  levels.insert(levels.begin(), SimdLevel::Scalar);
  for (SimdLevel level : levels) {
    for (int H : {1, 4})
      for (bool mean : {false, true}) {
        const int F = mean ? 64 : 64 / H, out_w = mean ? F : H * F;
        const GatHeads heads = mean ? GatHeads::Mean : GatHeads::Concat;
        const auto wh = random_vec<float>(size_t(g.n) * H * F, 502), sl = random_vec<float>(size_t(g.n) * H, 503, -2, 2);
        const auto sr = random_vec<float>(size_t(g.n) * H, 504, -2, 2), dout = random_vec<float>(size_t(g.n) * out_w, 505);
        const auto al = random_vec<float>(H * F, 506), ar = random_vec<float>(H * F, 507);
        const size_t nnz = g.row_ptr[g.n];
        std::vector<float> out(size_t(g.n) * out_w), alpha(nnz * H), out_o(out.size()), alpha_o(alpha.size());
        std::vector<float> dpre(nnz * H), dsl(size_t(g.n) * H), dwh(wh.size()), dal(H * F), dar(H * F);
        std::vector<float> dwh_o(wh.size()), dal_o(H * F), dar_o(H * F);
        set_simd_override(level);
        gat_aggregate_forward(out.data(), alpha.data(), wh.data(), sl.data(), sr.data(), g.view(), H, F, heads, 0, g.n);
        gat_aggregate_backward_rows(dpre.data(), dsl.data(), dout.data(), alpha.data(), wh.data(), sl.data(), sr.data(),
                                    g.view(), H, F, heads, 0, g.n);
        gat_aggregate_backward_cols(dwh.data(), dal.data(), dar.data(), dout.data(), alpha.data(), dpre.data(),
                                    dsl.data(), wh.data(), al.data(), ar.data(), g.tview(), H, F, heads, 0, g.n);
        clear_simd_override();
        oracle.forward(out_o.data(), alpha_o.data(), wh.data(), sl.data(), sr.data(), H, F, heads);
        oracle.backward(dwh_o.data(), dal_o.data(), dar_o.data(), dout.data(), wh.data(), sl.data(), sr.data(),
                        al.data(), ar.data(), H, F, heads);
        const std::string tag = std::string(simd_name(level)) + " H=" + std::to_string(H) + (mean ? " mean" : " concat");
        expect_close(out, out_o, 1e-5, tag + " out");
        expect_close(alpha, alpha_o, 1e-5, tag + " alpha");
        expect_close(dwh, dwh_o, 1e-5, tag + " dwh");
        expect_close(dal, dal_o, 1e-4, tag + " da_l");  // sums over all 45 rows
        expect_close(dar, dar_o, 1e-4, tag + " da_r");
      }
  }
}

}  // namespace
}  // namespace matgat::test
