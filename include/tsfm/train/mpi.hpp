// The processes of an MPI job as a Group (core/group.hpp), for data-parallel training:
// MPI_COMM_WORLD, sums by MPI_Allreduce, broadcasts by MPI_Bcast. Needs MPI (CMake: link
// tsfm::mpi, which TSFM_MPI builds); this header is not part of tsfm.hpp.
//
// Every process gets the same bits from a sum: MPI_Allreduce's result is the same on every
// process in the implementations we run on (OpenMPI's algorithms reduce each element in one order
// and distribute it), and the trainer checks the weights' bits at every checkpoint.
//
// Faults: a process that dies ends the job (mpirun, srun), and an error on one process is made an
// abort of all (MpiSession::abort), so that no process waits in a collective for a peer that is
// gone. Our code has no wait of its own.
#pragma once
#include <mpi.h>

#include <algorithm>
#include <climits>
#include <cstdlib>
#include <string>

#include "../core/error.hpp"
#include "../core/group.hpp"

namespace tsfm::train {

// True when a launcher (mpirun / mpiexec, srun, a PMI) started this process.
inline bool launched_by_mpi() {
  for (const char* v : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK", "PMI_SIZE"})
    if (std::getenv(v)) return true;
  return false;
}

namespace detail {
inline void mpi_check(int rc, const char* what) {
  if (rc == MPI_SUCCESS) return;
  char text[MPI_MAX_ERROR_STRING];
  int len = 0;
  MPI_Error_string(rc, text, &len);
  throw Error(std::string("MPI: ") + what + " failed: " + std::string(text, std::size_t(len)));
}
}  // namespace detail

// MPI_Init on construction (only the calling thread calls MPI), MPI_Finalize on destruction.
class MpiSession {
 public:
  MpiSession(int& argc, char**& argv) {
    int provided = 0;
    detail::mpi_check(MPI_Init_thread(&argc, &argv, MPI_THREAD_FUNNELED, &provided),
                      "MPI_Init_thread");
    MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
  }
  ~MpiSession() { MPI_Finalize(); }
  MpiSession(const MpiSession&) = delete;
  MpiSession& operator=(const MpiSession&) = delete;
  // Ends every process of the job with `code`: after an error on this one, so that none waits.
  [[noreturn]] static void abort(int code) {
    MPI_Abort(MPI_COMM_WORLD, code);
    std::_Exit(code);
  }
};

class MpiGroup : public Group {
 public:
  MpiGroup() {
    detail::mpi_check(MPI_Comm_rank(MPI_COMM_WORLD, &rank_), "MPI_Comm_rank");
    detail::mpi_check(MPI_Comm_size(MPI_COMM_WORLD, &size_), "MPI_Comm_size");
  }
  int rank() const override { return rank_; }
  int size() const override { return size_; }
  void sum(double* v, Index n) override { reduce(v, n, MPI_DOUBLE); }
  void sum(float* v, Index n) override { reduce(v, n, MPI_FLOAT); }
  void broadcast(void* p, std::size_t n, int root) override {
    auto* b = static_cast<char*>(p);
    for (std::size_t done = 0; done < n;) {  // MPI counts are ints
      const int c = static_cast<int>(std::min<std::size_t>(n - done, INT_MAX));
      detail::mpi_check(MPI_Bcast(b + done, c, MPI_BYTE, root, MPI_COMM_WORLD), "MPI_Bcast");
      done += std::size_t(c);
    }
  }
  bool any(bool mine) override {
    int v = mine ? 1 : 0;
    detail::mpi_check(MPI_Allreduce(MPI_IN_PLACE, &v, 1, MPI_INT, MPI_MAX, MPI_COMM_WORLD),
                      "MPI_Allreduce");
    return v != 0;
  }

 private:
  // In pieces of kPiece bytes: OpenMPI 4.1 sums one 107 MB buffer (the gradients) over shared
  // memory in 210 ms, the same in pieces of 4 to 16 MB in 19 to 20 ms (bench_allreduce, 2 ranks).
  static constexpr std::size_t kPiece = std::size_t(8) << 20;
  template <class T>
  void reduce(T* v, Index n, MPI_Datatype type) {
    const Index piece = Index(kPiece / sizeof(T));
    for (Index done = 0; done < n;) {
      const int c = static_cast<int>(std::min<Index>(n - done, piece));
      detail::mpi_check(MPI_Allreduce(MPI_IN_PLACE, v + done, c, type, MPI_SUM, MPI_COMM_WORLD),
                        "MPI_Allreduce");
      done += c;
    }
  }
  int rank_ = 0, size_ = 1;
};

}  // namespace tsfm::train
