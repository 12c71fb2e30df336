// The controller's two hot loops as XLA FFI custom calls for the CPU (dpmpb/native.py builds and registers them).
//
// dpmpb_mpc_forward: expand B candidate control sequences through the network (dpmpb/control.py `_forward`), keeping
// what the backward pass needs. dpmpb_mpc_backward: d(loss)/d(u_seq) of one candidate from its stored activations
// (dpmpb/control.py `_backward`). Same arithmetic as the JAX versions, arranged for a few rows on a CPU: register-
// blocked AVX2 products with the bias and activation applied on the rows just written, weights used in place.
// Two threads share the work: several candidates are split between them (each runs its rows through every step, so
// they meet once per call); one sequence (the backward pass) or a few candidates give the second thread the LSTMs'
// recurrent products, which are off the critical path (see Relay), and in the backward pass half of one product on
// it (see Handover).
//
// Weights: one float32 vector, packed by dpmpb/native.py `pack` in the order of `Net` below.
// Start: [base0 (e1) | base1 (e1) | h1 (l1) | c1 (l1) | h2 (l2) | c2 (l2)]: the first layer's pre-activation without
// the u and fed-back terms at step 0 and at later steps, and the initial LSTM state.

#include <immintrin.h>
#include <linux/futex.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <climits>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <mutex>
#include <pthread.h>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

// ---- sizes and offsets ------------------------------------------------------------------------------------------
struct Sizes {
  int64_t U, NY, e1, e2, e3, l1, l2, d1, d2, d3;
};

// The forward pass reads each matrix W (K, N) as panels of 16 columns (see `gemm`).
constexpr int64_t kPanel = 16;

inline int64_t panels(int64_t n) { return (n + kPanel - 1) / kPanel; }

struct Mat {
  const float* rows;    // (K, N) row-major: the backward pass's products with W transposed
  const float* panels;  // the forward pass's layout
  int64_t K, N;
};

struct Net {  // the network's matrices (in, out) and biases
  Mat w0, w1, w2, lw1, lw2, dw0, dw1, dw2, wo;
  const float *b1, *b2, *lb1, *lb2, *db0, *db1, *db2, *bo;
};

// Packed by dpmpb/native.py `pack`: every matrix row-major, then the biases, then every matrix as panels.
struct Shape {
  int64_t K, N;
};

std::vector<Shape> matrices(const Sizes& z) {
  return {{z.U + z.NY, z.e1}, {z.e1, z.e2}, {z.e2, z.e3}, {z.e3 + z.l1, 4 * z.l1}, {z.l1 + z.l2, 4 * z.l2},
          {z.l2, z.d1},       {z.d1, z.d2}, {z.d2, z.d3}, {z.d3, z.NY}};
}

std::vector<int64_t> biases(const Sizes& z) { return {z.e2, z.e3, 4 * z.l1, 4 * z.l2, z.d1, z.d2, z.d3, z.NY}; }

int64_t packed_size(const Sizes& z) {
  int64_t n = 0;
  for (auto m : matrices(z)) n += m.K * m.N + m.K * panels(m.N) * kPanel;
  for (auto b : biases(z)) n += b;
  return n;
}

Net unpack(const float* p, const Sizes& z) {
  auto ms = matrices(z);
  auto bs = biases(z);
  std::vector<Mat> mat(ms.size());
  for (size_t i = 0; i < ms.size(); ++i) {
    mat[i] = Mat{p, nullptr, ms[i].K, ms[i].N};
    p += ms[i].K * ms[i].N;
  }
  std::vector<const float*> bias(bs.size());
  for (size_t i = 0; i < bs.size(); ++i) {
    bias[i] = p;
    p += bs[i];
  }
  for (size_t i = 0; i < ms.size(); ++i) {
    mat[i].panels = p;
    p += ms[i].K * panels(ms[i].N) * kPanel;
  }
  return Net{mat[0],  mat[1],  mat[2],  mat[3],  mat[4],  mat[5],  mat[6],  mat[7], mat[8],
             bias[0], bias[1], bias[2], bias[3], bias[4], bias[5], bias[6], bias[7]};
}

// Per (candidate, step) record: the inputs and activations of one step, laid out so that each layer's input is
// contiguous ([u | y_prev], [a2 | h1_prev], [h1 | h2_prev]).
struct Rec {
  int64_t x0, a0, a1, a2, h1p, h1, h2p, gt1, gt2, c1, tc1, c2, tc2, h2, o0, o1, o2, size;
};

Rec record(const Sizes& z) {
  Rec r;
  int64_t at = 0;
  auto put = [&at](int64_t n) {
    int64_t o = at;
    at += n;
    return o;
  };
  r.x0 = put(z.U + z.NY);
  r.a0 = put(z.e1);
  r.a1 = put(z.e2);
  r.a2 = put(z.e3);
  r.h1p = put(z.l1);
  r.h1 = put(z.l1);
  r.h2p = put(z.l2);
  r.gt1 = put(4 * z.l1);  // activated gates: sigmoid(i), sigmoid(f), tanh(g), sigmoid(o)
  r.gt2 = put(4 * z.l2);
  r.c1 = put(z.l1);
  r.tc1 = put(z.l1);
  r.c2 = put(z.l2);
  r.tc2 = put(z.l2);
  r.h2 = put(z.l2);
  r.o0 = put(z.d1);
  r.o1 = put(z.d2);
  r.o2 = put(z.d3);
  r.size = at;
  return r;
}

// ---- elementwise ----------------------------------------------------------------------------------------------
// tanh as Eigen's (and XLA's CPU backend's) rational approximation, so the results match the JAX path closely.
constexpr float kClamp = 7.99881172180175781f;
constexpr float kA[7] = {4.89352455891786e-03f, 6.37261928875436e-04f, 1.48572235717979e-05f,
                         5.12229709037114e-08f, -8.60467152213735e-11f, 2.00018790482477e-13f,
                         -2.76076847742355e-16f};
constexpr float kB[4] = {4.89352518554385e-03f, 2.26843463243900e-03f, 1.18534705686654e-04f,
                         1.19825839466702e-06f};

inline float tanh1(float v) {
  if (std::fabs(v) < 0.0004f) return v;
  float x = std::fmin(std::fmax(v, -kClamp), kClamp), x2 = x * x;
  float p = std::fma(x2, kA[6], kA[5]);
  for (int i = 4; i >= 0; --i) p = std::fma(x2, p, kA[i]);
  float q = std::fma(x2, kB[3], kB[2]);
  q = std::fma(x2, q, kB[1]);
  q = std::fma(x2, q, kB[0]);
  return x * p / q;
}

#ifdef __AVX2__
inline __m256 tanh8(__m256 v) {
  const __m256 sign = _mm256_set1_ps(-0.0f);
  __m256 tiny = _mm256_cmp_ps(_mm256_andnot_ps(sign, v), _mm256_set1_ps(0.0004f), _CMP_LT_OQ);
  __m256 x = _mm256_max_ps(_mm256_min_ps(v, _mm256_set1_ps(kClamp)), _mm256_set1_ps(-kClamp));
  __m256 x2 = _mm256_mul_ps(x, x);
  __m256 p = _mm256_fmadd_ps(x2, _mm256_set1_ps(kA[6]), _mm256_set1_ps(kA[5]));
  for (int i = 4; i >= 0; --i) p = _mm256_fmadd_ps(x2, p, _mm256_set1_ps(kA[i]));
  __m256 q = _mm256_fmadd_ps(x2, _mm256_set1_ps(kB[3]), _mm256_set1_ps(kB[2]));
  q = _mm256_fmadd_ps(x2, q, _mm256_set1_ps(kB[1]));
  q = _mm256_fmadd_ps(x2, q, _mm256_set1_ps(kB[0]));
  return _mm256_blendv_ps(_mm256_div_ps(_mm256_mul_ps(x, p), q), v, tiny);
}
#endif

void tanh_inplace(float* a, int64_t n) {
  int64_t i = 0;
#ifdef __AVX2__
  for (; i + 8 <= n; i += 8) _mm256_storeu_ps(a + i, tanh8(_mm256_loadu_ps(a + i)));
#endif
  for (; i < n; ++i) a[i] = tanh1(a[i]);
}

// sigmoid(x) = (1 + tanh(x / 2)) / 2
void sigmoid_inplace(float* a, int64_t n) {
  int64_t i = 0;
#ifdef __AVX2__
  const __m256 half = _mm256_set1_ps(0.5f);
  for (; i + 8 <= n; i += 8) {
    __m256 t = tanh8(_mm256_mul_ps(_mm256_loadu_ps(a + i), half));
    _mm256_storeu_ps(a + i, _mm256_fmadd_ps(t, half, half));
  }
#endif
  for (; i < n; ++i) a[i] = 0.5f * tanh1(0.5f * a[i]) + 0.5f;
}

// ---- products -------------------------------------------------------------------------------------------------
// The forward pass reads W (K, N) as panels of 16 columns, panel p = W[:, 16p:16p+16] stored K x 16 contiguously
// (zero columns past N): the product streams through memory in order, and a panel (16 KB for K = 256) stays in L1
// while every block of rows uses it.
#ifdef __AVX2__
// Y[r, 0:16] = init + X[r, :K] @ panel, r < MR; KS accumulator sets (alternate k) keep enough FMAs in flight for
// few rows. m0, m1: the columns to store (fewer than 16 in the last panel of a matrix whose N is not a multiple).
template <int MR, int KS>
inline void panel_rows(int64_t K, const float* X, int64_t ldx, const float* P, const float* init, float* Y,
                       int64_t ldy, __m256i m0, __m256i m1, bool full) {
  __m256 acc[KS][MR][2];
  __m256 b0 = init ? _mm256_maskload_ps(init, m0) : _mm256_setzero_ps();
  __m256 b1 = init ? _mm256_maskload_ps(init + 8, m1) : _mm256_setzero_ps();
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r) {
    acc[0][r][0] = b0;
    acc[0][r][1] = b1;
#pragma GCC unroll 4
    for (int s = 1; s < KS; ++s) acc[s][r][0] = acc[s][r][1] = _mm256_setzero_ps();
  }
  int64_t k = 0;
  for (; k + KS <= K; k += KS) {
#pragma GCC unroll 4
    for (int s = 0; s < KS; ++s) {
      const float* w = P + (k + s) * kPanel;
      __m256 w0 = _mm256_loadu_ps(w), w1 = _mm256_loadu_ps(w + 8);
      // In registers: the compiler would otherwise load them again for every row (measured: 2-4 rows 15-25% slower)
      if (MR > 1 && MR < 5) __asm__("" : "+x"(w0), "+x"(w1));
#pragma GCC unroll 8
      for (int r = 0; r < MR; ++r) {
        __m256 a = _mm256_broadcast_ss(X + r * ldx + k + s);
        acc[s][r][0] = _mm256_fmadd_ps(a, w0, acc[s][r][0]);
        acc[s][r][1] = _mm256_fmadd_ps(a, w1, acc[s][r][1]);
      }
    }
  }
  for (; k < K; ++k) {
    const float* w = P + k * kPanel;
    __m256 w0 = _mm256_loadu_ps(w), w1 = _mm256_loadu_ps(w + 8);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      __m256 a = _mm256_broadcast_ss(X + r * ldx + k);
      acc[0][r][0] = _mm256_fmadd_ps(a, w0, acc[0][r][0]);
      acc[0][r][1] = _mm256_fmadd_ps(a, w1, acc[0][r][1]);
    }
  }
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r) {
    __m256 y0 = acc[0][r][0], y1 = acc[0][r][1];
#pragma GCC unroll 4
    for (int s = 1; s < KS; ++s) {
      y0 = _mm256_add_ps(y0, acc[s][r][0]);
      y1 = _mm256_add_ps(y1, acc[s][r][1]);
    }
    if (full) {
      _mm256_storeu_ps(Y + r * ldy, y0);
      _mm256_storeu_ps(Y + r * ldy + 8, y1);
    } else {
      _mm256_maskstore_ps(Y + r * ldy, m0, y0);
      _mm256_maskstore_ps(Y + r * ldy + 8, m1, y1);
    }
  }
}

inline __m256i lane_mask(int64_t valid) {  // lanes i < valid
  const __m256i lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
  return _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int>(valid)), lanes);
}
#endif

// Y[r, :N] = init + X[r, :K] @ W, r < M; `P` W's panels, `KP` their rows (K < KP: rows P's first K of a larger
// matrix, P offset to its first row); init a row broadcast to every row (a bias), or zero. ldx 0: one row for all.
void gemm(int64_t M, int64_t K, int64_t N, const float* X, int64_t ldx, const float* P, int64_t KP, const float* init,
          float* Y, int64_t ldy) {
  const int64_t blocks = (M + 5) / 6;  // blocks of rows as even as possible, at most 6 rows (12 accumulators)
  for (int64_t p = 0; p < panels(N); ++p) {
    const int64_t n = p * kPanel, valid = N - n < kPanel ? N - n : kPanel;
    const float* panel = P + p * KP * kPanel;
    const float* in = init ? init + n : nullptr;
#ifdef __AVX2__
    const __m256i m0 = lane_mask(valid), m1 = lane_mask(valid - 8);
    const bool full = valid == kPanel;
    for (int64_t i = 0, r0 = 0; i < blocks; ++i) {
      const int64_t r1 = M * (i + 1) / blocks;
      const float* x = X + r0 * ldx;
      float* y = Y + r0 * ldy + n;
      switch (r1 - r0) {
        case 1: panel_rows<1, 4>(K, x, ldx, panel, in, y, ldy, m0, m1, full); break;
        case 2: panel_rows<2, 2>(K, x, ldx, panel, in, y, ldy, m0, m1, full); break;
        case 3: panel_rows<3, 2>(K, x, ldx, panel, in, y, ldy, m0, m1, full); break;
        case 4: panel_rows<4, 1>(K, x, ldx, panel, in, y, ldy, m0, m1, full); break;
        case 5: panel_rows<5, 1>(K, x, ldx, panel, in, y, ldy, m0, m1, full); break;
        default: panel_rows<6, 1>(K, x, ldx, panel, in, y, ldy, m0, m1, full); break;
      }
      r0 = r1;
    }
#else
    for (int64_t r = 0; r < M; ++r) {
      float* y = Y + r * ldy + n;
      for (int64_t c = 0; c < valid; ++c) y[c] = in ? in[c] : 0.0f;
      for (int64_t k = 0; k < K; ++k) {
        const float a = X[r * ldx + k];
        for (int64_t c = 0; c < valid; ++c) y[c] += a * panel[k * kPanel + c];
      }
    }
#endif
  }
}

// y[k] = sum_n g[n] W[k, n], k < K: the product with W transposed, W used in place.
void gemv_t(int64_t K, int64_t N, const float* W, const float* g, float* y) {
  int64_t k = 0;
#ifdef __AVX2__
  for (; k + 4 <= K; k += 4) {
    const float* w = W + k * N;
    __m256 a0 = _mm256_setzero_ps(), a1 = a0, a2 = a0, a3 = a0;
    int64_t n = 0;
    for (; n + 8 <= N; n += 8) {
      __m256 gv = _mm256_loadu_ps(g + n);
      a0 = _mm256_fmadd_ps(gv, _mm256_loadu_ps(w + n), a0);
      a1 = _mm256_fmadd_ps(gv, _mm256_loadu_ps(w + N + n), a1);
      a2 = _mm256_fmadd_ps(gv, _mm256_loadu_ps(w + 2 * N + n), a2);
      a3 = _mm256_fmadd_ps(gv, _mm256_loadu_ps(w + 3 * N + n), a3);
    }
    // horizontal sums of the four accumulators into one vector of 4
    __m256 s01 = _mm256_hadd_ps(a0, a1), s23 = _mm256_hadd_ps(a2, a3);
    __m256 s = _mm256_hadd_ps(s01, s23);
    __m128 r = _mm_add_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps(s, 1));
    alignas(16) float out[4];
    _mm_store_ps(out, r);
    for (int i = 0; i < 4; ++i) {
      float v = out[i];
      for (int64_t m = n; m < N; ++m) v += g[m] * w[i * N + m];
      y[k + i] = v;
    }
  }
#endif
  for (; k < K; ++k) {
    const float* w = W + k * N;
    float v = 0.0f;
    for (int64_t n = 0; n < N; ++n) v += g[n] * w[n];
    y[k] = v;
  }
}

// ---- threads ------------------------------------------------------------------------------------------------------
int64_t now_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

// Contention: with more busy threads than cores, a pass on two threads waits for the one that is not running (with a
// busy process beside it, a light control step took 7.9 ms on two spinning threads, 240 ms under nice, against
// 3.6 ms on one). Three passes in a
// row that each waited over 0.5 ms for the other thread's work (`slow_wait`, set by Count::wait_until) make the next
// 200 ms of passes run on one thread; then two are tried again. (On this quiet but shared VM that happens a few
// times a minute: heavy up to 2% slower, light no slower; with a busy process beside it, a light step takes 3.7 ms.)
std::atomic<int64_t> solo_until{0}, contended{0};
std::atomic<int> slow_streak{0};
thread_local bool slow_wait = false;

bool solo() { return now_ns() < solo_until.load(std::memory_order_relaxed); }

// After a two-thread pass on this thread.
void after_two_threads() {
  if (!slow_wait) {
    slow_streak.store(0, std::memory_order_relaxed);
    return;
  }
  slow_wait = false;
  if (slow_streak.fetch_add(1, std::memory_order_relaxed) + 1 < 3) return;
  slow_streak.store(0, std::memory_order_relaxed);
  solo_until.store(now_ns() + 200'000'000, std::memory_order_relaxed);
  contended.fetch_add(1, std::memory_order_relaxed);
}

// A count that one thread changes and another waits on. The waiter spins first (the answer usually comes within
// microseconds), then sleeps in the kernel until the count changes, so that a thread it waits for that was
// descheduled (more runnable threads than cores) can run.
class Count {
 public:
  void set(int32_t v) {
    v_.store(v, std::memory_order_seq_cst);
    wake();
  }
  void add(int32_t d) {
    v_.fetch_add(d, std::memory_order_seq_cst);
    wake();
  }
  template <class F>
  void wait_until(F ok, bool telling = false) const {  // until ok(count); telling: a long wait sets slow_wait
    const auto since = std::chrono::steady_clock::now();
    bool slept = false;
    for (int spins = 1;; ++spins) {
      int32_t v = v_.load(std::memory_order_acquire);
      if (ok(v)) {
        if (telling && slept && std::chrono::steady_clock::now() - since > kSlow) slow_wait = true;
        return;
      }
      if (spins % 64 != 0 || std::chrono::steady_clock::now() - since < kSpin) {
        _mm_pause();
        continue;
      }
      slept = true;
      sleepers_.fetch_add(1, std::memory_order_seq_cst);
      v = v_.load(std::memory_order_seq_cst);
      if (!ok(v)) syscall(SYS_futex, raw(), FUTEX_WAIT_PRIVATE, v, nullptr, nullptr, 0);
      sleepers_.fetch_sub(1, std::memory_order_relaxed);
    }
  }

 private:
  static constexpr std::chrono::microseconds kSpin{50};
  static constexpr std::chrono::microseconds kSlow{500};
  int32_t* raw() const { return reinterpret_cast<int32_t*>(const_cast<std::atomic<int32_t>*>(&v_)); }
  void wake() {
    if (sleepers_.load(std::memory_order_seq_cst) > 0)
      syscall(SYS_futex, raw(), FUTEX_WAKE_PRIVATE, INT32_MAX, nullptr, nullptr, 0);
  }
  static_assert(sizeof(std::atomic<int32_t>) == sizeof(int32_t), "a futex is a plain int");
  std::atomic<int32_t> v_{0};
  mutable std::atomic<int32_t> sleepers_{0};
};

// A few persistent workers that spin a while after each task (a control step's next call comes within
// microseconds) and then sleep. One caller at a time; a concurrent caller runs its work alone, and so does a forked
// child (it has no workers). The workers live as long as the process.
//
// A task is published as one atomic word, (generation << 16) | n: a worker reads once which task it is and how many
// threads take part, so it never mixes one task's generation with another's thread count. Only the n - 1 workers
// with index < n read the task and count down `pending_`; the caller returns once all of them have, so it cannot
// publish the next task while one of them still reads this one. A worker that slept through a task it was not part
// of simply sees a later word.
std::atomic<bool> forked{false};

class Pool {
 public:
  explicit Pool(int workers) {
    pthread_atfork(nullptr, nullptr, [] { forked.store(true); });
    for (int i = 0; i < workers; ++i) threads_.emplace_back([this, i] { loop(i + 1); });
  }
  int size() const { return static_cast<int>(threads_.size()) + 1; }

  // task(i) for i < n (n <= size()), i = 0 on the calling thread; false (nothing run) if another caller has it.
  bool run(int n, const std::function<void(int)>& task) {
    if (forked.load()) return false;
    std::unique_lock<std::mutex> busy(busy_, std::try_to_lock);
    if (!busy.owns_lock()) return false;
    task_.store(&task, std::memory_order_relaxed);
    pending_.set(n - 1);
    {
      std::lock_guard<std::mutex> lk(m_);
      generation_ += 1;
      word_.store(generation_ << kCountBits | static_cast<uint64_t>(n), std::memory_order_release);
    }
    cv_.notify_all();
    task(0);
    pending_.wait_until([](int32_t v) { return v <= 0; });
    return true;
  }

 private:
  static constexpr int kCountBits = 16;
  void loop(int index) {
    uint64_t seen = 0;  // the word before the first task (a thread that starts late still sees the task it is in)
    for (;;) {
      auto since = std::chrono::steady_clock::now();
      int spins = 0;
      uint64_t word;
      while ((word = word_.load(std::memory_order_acquire)) == seen) {
        _mm_pause();
        if (++spins % 256 == 0 && std::chrono::steady_clock::now() - since > std::chrono::milliseconds(1)) {
          std::unique_lock<std::mutex> lk(m_);
          cv_.wait(lk, [&] { return word_.load(std::memory_order_acquire) != seen; });
        }
      }
      seen = word;
      if (index < static_cast<int>(word & ((uint64_t{1} << kCountBits) - 1))) {
        (*task_.load(std::memory_order_relaxed))(index);
        pending_.add(-1);
      }
    }
  }

  std::vector<std::thread> threads_;
  std::mutex m_, busy_;
  std::condition_variable cv_;
  uint64_t generation_ = 0;        // the caller's count of tasks (under busy_)
  std::atomic<uint64_t> word_{0};  // the current task: (generation << kCountBits) | threads taking part
  Count pending_;
  std::atomic<const std::function<void(int)>*> task_{nullptr};
};

// DPMPB_THREADS as given (1 to 64: more threads than cores run correctly, only slower), else 2 if the CPU has them.
int thread_count() {
  if (const char* env = std::getenv("DPMPB_THREADS")) return std::min(std::max(std::atoi(env), 1), 64);
  int hw = static_cast<int>(std::thread::hardware_concurrency());
  return hw == 1 ? 1 : 2;
}

Pool& pool() {  // never destroyed: its threads end with the process
  static Pool* p = new Pool(thread_count() - 1);
  return *p;
}

// ---- two threads on one sequence ----------------------------------------------------------------------------------
// The LSTMs' recurrent products (W_h h_prev in the forward pass, d gates W_h^T in the backward pass) are off the
// critical path: their inputs are ready most of a step before their results are needed. For few candidates, a
// second thread computes them while the first runs everything else, so that each streams only its part of the
// weights. The threads hand over through two counters: the first posts its n-th input, the second its n-th result.
struct Relay {
  alignas(64) Count posted;
  alignas(64) Count done;
  // The first thread waits for result n. From n = 2 the other thread is known to run (before, it may be a worker
  // waking up), so a long wait is contention.
  void await_result(int64_t n) const {
    done.wait_until([n](int32_t v) { return v >= n; }, n >= 2);
  }
  void await_input(int64_t n) const {  // the second thread waits for input n
    posted.wait_until([n](int32_t v) { return v >= n; });
  }
  void post(int64_t n) { posted.set(static_cast<int32_t>(n)); }
  void finish(int64_t n) { done.set(static_cast<int32_t>(n)); }
};

// first() here and second() on a worker at the same time, if two threads are free and the CPU was not found busy
// (see solo); false: neither ran.
bool run_pair(const std::function<void()>& first, const std::function<void()>& second) {
  Pool& p = pool();
  if (p.size() < 2 || solo()) return false;
  if (!p.run(2, [&](int i) { i == 0 ? first() : second(); })) return false;
  after_two_threads();
  return true;
}

// ---- the forward pass -----------------------------------------------------------------------------------------
// The recurrent products of a forward pass split by product: relay, and (M, 4 l1), (M, 4 l2) results.
struct Recurrent {
  Relay* relay;
  float *r1, *r2;
};

// Rows [b0, b1) of the candidates u (B, N, U) -> y (B, N, NY), records rec (B, N, R.size). With `rc`, the LSTMs'
// recurrent products come from forward_recurrent on another thread (the first LSTM's after post 2j + 1 of step j,
// the second's after post 2j + 2).
void forward_rows(const Sizes& z, const Net& w, const float* start, const float* u, int64_t steps, int64_t b0,
                  int64_t b1, float* y, float* rec, const Recurrent* rc) {
  const Rec R = record(z);
  const int64_t M = b1 - b0, ld = steps * R.size;  // consecutive candidates' records of one step are ld apart
  const float *base0 = start, *base1 = start + z.e1, *h1_0 = base1 + z.e1, *c1_0 = h1_0 + z.l1,
              *h2_0 = c1_0 + z.l1, *c2_0 = h2_0 + z.l2;

  // a tanh layer: the product (bias included), then tanh on the rows written
  auto dense = [&](float* q, int64_t K, int64_t N, int64_t in, const Mat& m, const float* b, int64_t out) {
    gemm(M, K, N, q + in, ld, m.panels, m.K, b, q + out, ld);
    for (int64_t r = 0; r < M; ++r) tanh_inplace(q + r * ld + out, N);
  };
  // an LSTM over input rows [in, in + Kx) and the recurrent ones after them: the gates' pre-activations, then the
  // cell (c_prev rows ld apart; it may be the c slot itself). rp: the recurrent product, ready after result `ready`.
  auto lstm = [&](float* q, int64_t Kx, int64_t l, int64_t in, const Mat& m, const float* b, int64_t gt, int64_t c,
                  int64_t tc, int64_t h, const float* c_prev, const float* rp, int64_t ready) {
    if (rp) {
      gemm(M, Kx, 4 * l, q + in, ld, m.panels, m.K, b, q + gt, ld);
      rc->relay->await_result(ready);
      for (int64_t r = 0; r < M; ++r) {
        float* g = q + r * ld + gt;
        const float* a = rp + r * 4 * l;
        for (int64_t i = 0; i < 4 * l; ++i) g[i] += a[i];
      }
    } else {
      gemm(M, m.K, 4 * l, q + in, ld, m.panels, m.K, b, q + gt, ld);
    }
    for (int64_t r = 0; r < M; ++r) {
      float* qr = q + r * ld;
      float *gi = qr + gt, *gf = gi + l, *gg = gi + 2 * l, *go = gi + 3 * l;
      sigmoid_inplace(gi, 2 * l);  // i and f
      tanh_inplace(gg, l);
      sigmoid_inplace(go, l);
      const float* cp = c_prev + r * ld;
      float *cc = qr + c, *t = qr + tc, *hh = qr + h;
      for (int64_t i = 0; i < l; ++i) cc[i] = gf[i] * cp[i] + gi[i] * gg[i];
      std::memcpy(t, cc, l * sizeof(float));
      tanh_inplace(t, l);
      for (int64_t i = 0; i < l; ++i) hh[i] = go[i] * t[i];
    }
  };

  for (int64_t j = 0; j < steps; ++j) {
    float* q = rec + (b0 * steps + j) * R.size;
    for (int64_t r = 0; r < M; ++r) {  // this step's inputs: u, the fed-back outputs, the LSTM state
      float* qr = q + r * ld;
      std::memcpy(qr + R.x0, u + ((b0 + r) * steps + j) * z.U, z.U * sizeof(float));
      if (j == 0) {
        std::memset(qr + R.x0 + z.U, 0, z.NY * sizeof(float));
        std::memcpy(qr + R.h1p, h1_0, z.l1 * sizeof(float));
        std::memcpy(qr + R.h2p, h2_0, z.l2 * sizeof(float));
        std::memcpy(qr + R.c1, c1_0, z.l1 * sizeof(float));  // c_prev of step 0, overwritten below
        std::memcpy(qr + R.c2, c2_0, z.l2 * sizeof(float));
      } else {
        const float* pr = qr - R.size;  // the same candidate's previous step
        std::memcpy(qr + R.x0 + z.U, y + ((b0 + r) * steps + j - 1) * z.NY, z.NY * sizeof(float));
        std::memcpy(qr + R.h1p, pr + R.h1, z.l1 * sizeof(float));
        std::memcpy(qr + R.h2p, pr + R.h2, z.l2 * sizeof(float));
      }
    }
    dense(q, z.U + z.NY, z.e1, R.x0, w.w0, j == 0 ? base0 : base1, R.a0);
    dense(q, z.e1, z.e2, R.a0, w.w1, w.b1, R.a1);
    dense(q, z.e2, z.e3, R.a1, w.w2, w.b2, R.a2);
    // step 0's c_prev was copied into this step's c slot; the cell reads each unit before it writes it
    lstm(q, z.e3, z.l1, R.a2, w.lw1, w.lb1, R.gt1, R.c1, R.tc1, R.h1, j == 0 ? q + R.c1 : q - R.size + R.c1,
         rc ? rc->r1 : nullptr, 2 * j + 1);
    if (rc) rc->relay->post(2 * j + 1);
    lstm(q, z.l1, z.l2, R.h1, w.lw2, w.lb2, R.gt2, R.c2, R.tc2, R.h2, j == 0 ? q + R.c2 : q - R.size + R.c2,
         rc ? rc->r2 : nullptr, 2 * j + 2);
    if (rc) rc->relay->post(2 * j + 2);
    dense(q, z.l2, z.d1, R.h2, w.dw0, w.db0, R.o0);
    dense(q, z.d1, z.d2, R.o0, w.dw1, w.db1, R.o1);
    dense(q, z.d2, z.d3, R.o1, w.dw2, w.db2, R.o2);
    gemm(M, z.d3, z.NY, q + R.o2, ld, w.wo.panels, w.wo.K, w.bo, y + (b0 * steps + j) * z.NY, steps * z.NY);
  }
}

// The second thread's part of forward_rows(..., 0, M, ..., &rc): h_prev W_h of both LSTMs, step by step.
void forward_recurrent(const Sizes& z, const Net& w, const float* start, int64_t steps, int64_t M, const float* rec,
                       const Recurrent& rc) {
  const Rec R = record(z);
  const int64_t ld = steps * R.size;
  const float *h1_0 = start + 2 * z.e1, *h2_0 = h1_0 + 2 * z.l1;
  for (int64_t j = 0; j < steps; ++j) {
    // h_prev: step 0's from start, one row for all; later, the previous step's records
    const float* h1 = j ? rec + (j - 1) * R.size + R.h1 : h1_0;
    const float* h2 = j ? rec + (j - 1) * R.size + R.h2 : h2_0;
    rc.relay->await_input(2 * j - 1);
    gemm(M, z.l1, 4 * z.l1, h1, j ? ld : 0, w.lw1.panels + z.e3 * kPanel, w.lw1.K, nullptr, rc.r1, 4 * z.l1);
    rc.relay->finish(2 * j + 1);
    rc.relay->await_input(2 * j);
    gemm(M, z.l2, 4 * z.l2, h2, j ? ld : 0, w.lw2.panels + z.l1 * kPanel, w.lw2.K, nullptr, rc.r2, 4 * z.l2);
    rc.relay->finish(2 * j + 2);
  }
}

// The 10 sizes native.py passes: U, N_y, e1, e2, e3, l1, l2, d1, d2, d3.
Sizes sizes_of(const int64_t* s) {
  return Sizes{s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], s[8], s[9]};
}

ffi::Error check(ffi::Span<const int64_t> s, int64_t weights) {
  if (s.size() != 10) return ffi::Error::InvalidArgument("dpmpb_mpc: sizes must have 10 entries");
  if (packed_size(sizes_of(&s[0])) != weights) return ffi::Error::InvalidArgument("dpmpb_mpc: packed weights' size");
  return ffi::Error::Success();
}

ffi::Error forward_impl(ffi::Buffer<ffi::F32> weights, ffi::Buffer<ffi::F32> start, ffi::Buffer<ffi::F32> u,
                        ffi::ResultBuffer<ffi::F32> y, ffi::ResultBuffer<ffi::F32> rec,
                        ffi::Span<const int64_t> sizes) {
  if (auto e = check(sizes, static_cast<int64_t>(weights.element_count())); e.failure()) return e;
  const Sizes z = sizes_of(&sizes[0]);
  const Net w = unpack(weights.typed_data(), z);
  auto dims = u.dimensions();
  if (dims.size() != 3 || dims[2] != z.U) return ffi::Error::InvalidArgument("dpmpb_mpc_forward: u is not (B, N, U)");
  const int64_t B = dims[0], steps = dims[1];
  const float* st = start.typed_data();
  const float* uu = u.typed_data();
  float* yy = y->typed_data();
  float* rr = rec->typed_data();
  // Up to 3 candidates: the recurrent products on the second thread (measured faster than splitting 2 or 3
  // candidates; from 4, the 4-row products' 8 accumulators bind and splitting the candidates is faster)
  if (B <= 3) {
    std::vector<float> scratch(static_cast<size_t>(B * 4 * (z.l1 + z.l2)));
    Relay relay;
    const Recurrent rc{&relay, scratch.data(), scratch.data() + B * 4 * z.l1};
    if (run_pair([&] { forward_rows(z, w, st, uu, steps, 0, B, yy, rr, &rc); },
                 [&] { forward_recurrent(z, w, st, steps, B, rr, rc); }))
      return ffi::Error::Success();
  }
  Pool& p = pool();
  // More: the threads split the candidates, each running its rows through every step, so they meet once per call.
  // (Splitting each layer's columns instead was measured slower: every layer's input then crosses cores.)
  const int n = static_cast<int>(std::min<int64_t>(B, p.size()));
  auto part = [&](int i) {
    const int64_t b0 = B * i / n, b1 = B * (i + 1) / n;
    forward_rows(z, w, st, uu, steps, b0, b1, yy, rr, nullptr);
  };
  if (n <= 1 || solo() || !p.run(n, part)) forward_rows(z, w, st, uu, steps, 0, B, yy, rr, nullptr);
  return ffi::Error::Success();
}

// ---- the backward pass ----------------------------------------------------------------------------------------
// d gates (pre-activation) and d c_prev of an LSTM cell from its stored activated gates and tanh(c).
void cell_backward(int64_t l, const float* gt, const float* c_prev, const float* tc, const float* dh, float* dc,
                   float* dg) {
  const float *i = gt, *f = gt + l, *gg = gt + 2 * l, *o = gt + 3 * l;
  for (int64_t k = 0; k < l; ++k) {
    float d = dc[k] + dh[k] * o[k] * (1.0f - tc[k] * tc[k]);
    dg[k] = d * gg[k] * i[k] * (1.0f - i[k]);
    dg[l + k] = d * c_prev[k] * f[k] * (1.0f - f[k]);
    dg[2 * l + k] = d * i[k] * (1.0f - gg[k] * gg[k]);
    dg[3 * l + k] = dh[k] * tc[k] * o[k] * (1.0f - o[k]);
    dc[k] = d * f[k];
  }
}

// What the recurrent products of a backward pass exchange: each LSTM's d gates at step j and d h_prev from them
// (needed at step j - 1), and, with two threads, their relay. With two threads the second also computes the last
// rows of d a2 = d gates1 W_x^T (the first LSTM's input product, on the critical path) while the first computes the
// others: the first thread otherwise streams 0.9 MB of the light preset's 1.4 MB of weights a step, the second
// 0.5 MB (measured: the backward pass 0.209 -> 0.191 ms; the same arithmetic, row by row).
struct Handover {
  explicit Handover(const Sizes& z)
      : dg1(4 * z.l1), dg2(4 * z.l2), dh1(z.l1), dh2(z.l2), da2(z.e3), split(z.e3 / 8 * 4) {}
  std::vector<float> dg1, dg2, dh1, dh2, da2;
  const int64_t split;  // the first thread's rows of d a2 (a multiple of 4, gemv_t's block)
  Relay relay;
  alignas(64) Count da2_done;  // steps whose rows [split, e3) of d a2 the second thread has computed
};

// d h_prev = d gates W_h^T: the LSTM matrix's rows after its first Kx (the recurrent input's).
inline void recurrent_t(const Mat& m, int64_t Kx, const float* dg, float* dh) {
  gemv_t(m.K - Kx, m.N, m.rows + Kx * m.N, dg, dh);
}

// One candidate's d(loss)/d(u_seq) `out` (N, U) from its records, given d(loss)/d(outputs) `dy` (N, NY). Two
// threads: `two`, and backward_recurrent on the other thread computes the recurrent products and part of d a2 (post n
// at step j: n = 2 (N - 1 - j) + 1 for the second LSTM's gates, + 2 for the first's). Step 0 skips what only feeds
// the initial state and the observed input.
void backward_seq(const Sizes& z, const Net& w, const float* records, int64_t steps, const float* c1_0,
                  const float* c2_0, const float* dy, float* out, Handover& ho, bool two) {
  const Rec R = record(z);
  auto buf = [](int64_t n) { return std::vector<float>(static_cast<size_t>(n), 0.0f); };
  // carried from step j + 1: cell states, fed-back outputs (and ho's d h_prev)
  std::vector<float> dc1 = buf(z.l1), dc2 = buf(z.l2), dfb = buf(z.NY);
  std::vector<float> gy = buf(z.NY), g3 = buf(z.d3), g2 = buf(z.d2), g1 = buf(z.d1), gh2 = buf(z.l2),
                     gh1 = buf(z.l1), ga1 = buf(z.e2), ga0 = buf(z.e1), t0 = buf(z.U + z.NY);
  float* t1 = ho.da2.data();
  float *dg1 = ho.dg1.data(), *dg2 = ho.dg2.data(), *dh1 = ho.dh1.data(), *dh2 = ho.dh2.data();
  // y = g @ W.T (+ add) (* (1 - act^2))
  auto back = [](const Mat& m, const float* g, float* yv, const float* add, const float* act) {
    gemv_t(m.K, m.N, m.rows, g, yv);
    for (int64_t k = 0; k < m.K; ++k) {
      if (add) yv[k] += add[k];
      if (act) yv[k] *= 1.0f - act[k] * act[k];
    }
  };
  for (int64_t j = steps - 1; j >= 0; --j) {
    const float* q = records + j * R.size;
    const float* c1p = j == 0 ? c1_0 : q - R.size + R.c1;
    const float* c2p = j == 0 ? c2_0 : q - R.size + R.c2;
    const int64_t n = 2 * (steps - 1 - j);  // posts before this step's
    for (int64_t i = 0; i < z.NY; ++i) gy[i] = dy[j * z.NY + i] + dfb[i];
    back(w.wo, gy.data(), g3.data(), nullptr, q + R.o2);
    back(w.dw2, g3.data(), g2.data(), nullptr, q + R.o1);
    back(w.dw1, g2.data(), g1.data(), nullptr, q + R.o0);
    if (two && n > 0) ho.relay.await_result(n - 1);  // dh2 from step j + 1 (zero at the last step)
    back(w.dw0, g1.data(), gh2.data(), dh2, nullptr);
    cell_backward(z.l2, q + R.gt2, c2p, q + R.tc2, gh2.data(), dc2.data(), dg2);
    if (j > 0 && two) ho.relay.post(n + 1);
    else if (j > 0) recurrent_t(w.lw2, z.l1, dg2, dh2);
    gemv_t(z.l1, w.lw2.N, w.lw2.rows, dg2, gh1.data());  // d h1: the rows of the input part
    if (two && n > 0) ho.relay.await_result(n);  // dh1 from step j + 1
    for (int64_t i = 0; i < z.l1; ++i) gh1[i] += dh1[i];
    cell_backward(z.l1, q + R.gt1, c1p, q + R.tc1, gh1.data(), dc1.data(), dg1);
    if (j > 0 && two) ho.relay.post(n + 2);
    else if (j > 0) recurrent_t(w.lw1, z.e3, dg1, dh1);
    if (j > 0 && two) {  // d a2: the other thread computes its rows from `split`
      gemv_t(ho.split, w.lw1.N, w.lw1.rows, dg1, t1);
      ho.da2_done.wait_until([n](int32_t v) { return v >= n / 2 + 1; }, n >= 2);  // contention: see Relay
    } else {
      gemv_t(z.e3, w.lw1.N, w.lw1.rows, dg1, t1);
    }
    for (int64_t i = 0; i < z.e3; ++i) t1[i] *= 1.0f - q[R.a2 + i] * q[R.a2 + i];
    back(w.w2, t1, ga1.data(), nullptr, q + R.a1);
    back(w.w1, ga1.data(), ga0.data(), nullptr, q + R.a0);
    if (j > 0) {
      back(w.w0, ga0.data(), t0.data(), nullptr, nullptr);  // [d u | d y_prev]
      std::memcpy(out + j * z.U, t0.data(), z.U * sizeof(float));
      std::memcpy(dfb.data(), t0.data() + z.U, z.NY * sizeof(float));
    } else {
      gemv_t(z.U, w.w0.N, w.w0.rows, ga0.data(), out);  // d u only: step 0's fed-back input is the observation
    }
  }
}

// The second thread's part of backward_seq(..., two = true).
void backward_recurrent(const Sizes& z, const Net& w, int64_t steps, Handover& ho) {
  for (int64_t n = 0; n < 2 * (steps - 1); n += 2) {
    ho.relay.await_input(n + 1);
    recurrent_t(w.lw2, z.l1, ho.dg2.data(), ho.dh2.data());
    ho.relay.finish(n + 1);
    ho.relay.await_input(n + 2);
    const int64_t k = ho.split, K = z.e3 - k;  // first the rows of d a2 the first thread waits for
    gemv_t(K, w.lw1.N, w.lw1.rows + k * w.lw1.N, ho.dg1.data(), ho.da2.data() + k);
    ho.da2_done.set(static_cast<int32_t>(n / 2 + 1));
    recurrent_t(w.lw1, z.e3, ho.dg1.data(), ho.dh1.data());
    ho.relay.finish(n + 2);
  }
}

ffi::Error backward_impl(ffi::Buffer<ffi::F32> weights, ffi::Buffer<ffi::F32> start, ffi::Buffer<ffi::F32> rec,
                         ffi::Buffer<ffi::S32> which, ffi::Buffer<ffi::F32> dy, ffi::ResultBuffer<ffi::F32> du,
                         ffi::Span<const int64_t> sizes) {
  if (auto e = check(sizes, static_cast<int64_t>(weights.element_count())); e.failure()) return e;
  const Sizes z = sizes_of(&sizes[0]);
  const Net w = unpack(weights.typed_data(), z);
  const Rec R = record(z);
  auto dims = rec.dimensions();
  if (dims.size() != 3 || dims[2] != R.size)
    return ffi::Error::InvalidArgument("dpmpb_mpc_backward: records are not (B, N, R)");
  const int64_t B = dims[0], steps = dims[1];
  const int64_t k = which.typed_data()[0];
  if (k < 0 || k >= B) return ffi::Error::InvalidArgument("dpmpb_mpc_backward: candidate index out of range");
  const float* records = rec.typed_data() + k * steps * R.size;
  const float *c1_0 = start.typed_data() + 2 * z.e1 + z.l1, *c2_0 = c1_0 + z.l1 + z.l2;
  const float* g = dy.typed_data();
  float* out = du->typed_data();
  Handover ho(z);
  if (steps > 1 && run_pair([&] { backward_seq(z, w, records, steps, c1_0, c2_0, g, out, ho, true); },
                            [&] { backward_recurrent(z, w, steps, ho); }))
    return ffi::Error::Success();
  backward_seq(z, w, records, steps, c1_0, c2_0, g, out, ho, false);
  return ffi::Error::Success();
}

}  // namespace

extern "C" int64_t dpmpb_mpc_record_size(const int64_t* s) {
  return record(sizes_of(s)).size;
}

extern "C" int dpmpb_mpc_threads() { return pool().size(); }

extern "C" int64_t dpmpb_mpc_contended() { return contended.load(); }

XLA_FFI_DEFINE_HANDLER_SYMBOL(dpmpb_mpc_forward, forward_impl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<ffi::Span<const int64_t>>("sizes"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(dpmpb_mpc_backward, backward_impl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Attr<ffi::Span<const int64_t>>("sizes"));
