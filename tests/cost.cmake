# Read by ctest after the tests are discovered: the longest tests start first, so that two at a
# time on two cores end together (a clean clone has no timing history for ctest to go by).
foreach(entry
    "trainer: files, logs with matching headers, and a resume that repeats the run exactly=90"
    "multispectral_loss: gradient check through both networks (MS)=80"
    "multispectral_loss: gradient check through both networks (T)=80"
    "multispectral_loss: gradient check through both networks (RGB)=80"
    "networks: gradient checks through both whole networks on random parameters=60"
    "networks built from the fused ops equal the unfused compositions bit for bit=40"
    "train_step: recomputing the networks' activations gives the same step, bit for bit=30"
    "train_step: steps on planned memory give the same numbers as on the ordinary path=30"
    "whole networks match the PyTorch formula-weight fixtures=20")
  string(FIND "${entry}" "=" eq REVERSE)
  string(SUBSTRING "${entry}" 0 ${eq} name)
  math(EXPR at "${eq} + 1")
  string(SUBSTRING "${entry}" ${at} -1 cost)
  set_tests_properties("${name}" PROPERTIES COST ${cost})
endforeach()
