// ControlLease in virtual time: owners share control, a lease runs out without requests and
// calls on_lost once, a lease of 0 ends with the owner's last connection, force is the only way
// past another owner.
#include "coil/daemon/control_lease.hpp"

#include <gtest/gtest.h>

#include <string>
#include <vector>

#include "daemon_test_support.hpp"

namespace coil::daemon {
namespace {

using namespace std::chrono_literals;
using Session = ControlLease::Session;

class ControlLeaseTest : public ::testing::Test, protected VirtualTime {
 protected:
  ControlLease lease_{*clock_, io_.get_executor(), [this](const ControlLease::Holder& h, std::string_view why) {
                        lost_.push_back(h.owner + ": " + std::string(why));
                      }};
  std::vector<std::string> lost_;
  const Session alice1_{1, "127.0.0.1:1001"}, alice2_{2, "127.0.0.1:1002"}, bob_{3, "127.0.0.1:1003"};
};

TEST_F(ControlLeaseTest, ConnectionsOfOneOwnerShareControlAndOthersAreLockedOut) {
  ASSERT_TRUE(lease_.acquire(alice1_, "alice@lab", std::nullopt, false).ok());
  ASSERT_TRUE(lease_.holder());
  EXPECT_EQ(lease_.holder()->owner, "alice@lab");
  EXPECT_DOUBLE_EQ(lease_.holder()->lease_s, ControlLease::kDefaultLease_s);
  // The first connection closes (one coilctl call ends); the next call of alice writes.
  lease_.closed(alice1_.id);
  ASSERT_TRUE(lease_.acquire(alice2_, "alice@lab", std::nullopt, false).ok());
  EXPECT_TRUE(lease_.require(alice2_).ok());
  EXPECT_EQ(lease_.holder()->session, alice2_.id);

  auto refused = lease_.acquire(bob_, "bob@lab", std::nullopt, false);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().reason, Reason::locked);
  EXPECT_NE(refused.error().message.find("alice@lab"), std::string::npos);
  EXPECT_EQ(lease_.require(bob_).error().reason, Reason::locked);
  EXPECT_EQ(lease_.release(bob_).error().reason, Reason::invalid_state);
  // The refused acquire did not make bob an owner of anything.
  EXPECT_EQ(lease_.holder()->owner, "alice@lab");
  EXPECT_TRUE(lost_.empty());
}

TEST_F(ControlLeaseTest, LeaseRunsOutWithoutRequestsAndEveryRequestRenewsIt) {
  ASSERT_TRUE(lease_.acquire(alice1_, "alice@lab", 10.0, false).ok());
  const auto t0 = clock_->now();
  EXPECT_EQ(lease_.holder()->expires, t0 + 10s);
  advance(9s);
  lease_.touch(alice1_);  // any request renews
  EXPECT_EQ(lease_.holder()->expires, t0 + 19s);
  lease_.touch(bob_);  // a request of another owner does not
  EXPECT_EQ(lease_.holder()->expires, t0 + 19s);
  advance(9s);
  ASSERT_TRUE(lease_.renew(alice1_).ok());
  // Acquiring again without a lease (each coilctl write does) keeps the 10 s.
  ASSERT_TRUE(lease_.acquire(alice1_, "alice@lab", std::nullopt, false).ok());
  EXPECT_DOUBLE_EQ(lease_.holder()->lease_s, 10.0);
  lease_.closed(alice1_.id);  // a lease does not depend on connections
  advance(9999ms);
  EXPECT_TRUE(lease_.holder());
  EXPECT_TRUE(lost_.empty());
  advance(1ms);
  EXPECT_FALSE(lease_.holder());
  ASSERT_EQ(lost_.size(), 1u);
  EXPECT_EQ(lost_[0], "alice@lab: its lease of 10 s ran out");
  // Free again: anyone may take it.
  EXPECT_TRUE(lease_.require(bob_).ok());
}

TEST_F(ControlLeaseTest, LeaseOfZeroEndsWithTheOwnersLastConnection) {
  ASSERT_TRUE(lease_.acquire(alice1_, "alice@lab", 0.0, false).ok());
  ASSERT_TRUE(lease_.acquire(alice2_, "alice@lab", 0.0, false).ok());
  lease_.closed(alice1_.id);
  EXPECT_TRUE(lease_.holder());
  run_until([] { return false; }, 10);  // no timer: nothing ends it but a close
  EXPECT_TRUE(lease_.holder());
  lease_.closed(alice2_.id);
  EXPECT_FALSE(lease_.holder());
  ASSERT_EQ(lost_.size(), 1u);
  EXPECT_EQ(lost_[0], "alice@lab: its last connection closed");
}

TEST_F(ControlLeaseTest, AConnectionWithoutANameHoldsControlWhileItIsOpen) {
  ASSERT_TRUE(lease_.require(bob_).ok());  // the first writer takes it
  EXPECT_FALSE(lease_.holder()->named);
  EXPECT_DOUBLE_EQ(lease_.holder()->lease_s, 0.0);
  EXPECT_EQ(lease_.require(alice1_).error().reason, Reason::locked);
  lease_.closed(alice1_.id);
  EXPECT_TRUE(lease_.holder());
  lease_.closed(bob_.id);
  EXPECT_FALSE(lease_.holder());
  EXPECT_EQ(lost_.size(), 1u);
}

TEST_F(ControlLeaseTest, ForceTakesControlAndTheFormerOwnersLeaseNoLongerCounts) {
  ASSERT_TRUE(lease_.acquire(alice1_, "alice@lab", 5.0, false).ok());
  ASSERT_TRUE(lease_.acquire(bob_, "bob@lab", 100.0, true).ok());
  EXPECT_EQ(lease_.holder()->owner, "bob@lab");
  EXPECT_EQ(lease_.require(alice1_).error().reason, Reason::locked);
  advance(6s);  // alice's old lease would have run out here
  EXPECT_TRUE(lost_.empty());
  EXPECT_EQ(lease_.holder()->owner, "bob@lab");
  ASSERT_TRUE(lease_.release(bob_).ok());
  EXPECT_FALSE(lease_.holder());
  advance(200s);
  EXPECT_TRUE(lost_.empty());  // a release is not a loss
}

TEST_F(ControlLeaseTest, AWriteTakesControlOnlyOnceAccepted) {
  int changes = 0;
  lease_.on_change([&] { ++changes; });
  auto took = lease_.require(bob_);
  ASSERT_TRUE(took.ok());
  EXPECT_TRUE(took.value());
  EXPECT_EQ(changes, 0);  // provisional: nobody is told yet
  lease_.withdraw(bob_);  // the write was refused (a limit, busy, ...)
  EXPECT_FALSE(lease_.holder());
  EXPECT_EQ(changes, 0);
  ASSERT_TRUE(lease_.acquire(alice1_, "alice@lab", std::nullopt, false).ok());  // not locked
  ASSERT_TRUE(lease_.release(alice1_).ok());
  changes = 0;
  ASSERT_TRUE(lease_.require(bob_).ok());
  lease_.confirm(bob_);
  EXPECT_EQ(changes, 1);
  EXPECT_EQ(lease_.holder()->session, bob_.id);
  lease_.withdraw(bob_);  // too late: a confirmed take stays
  EXPECT_TRUE(lease_.holder());
  // The holder's own write neither takes nor, until it succeeded, renews.
  EXPECT_FALSE(lease_.require(bob_).value());
}

TEST_F(ControlLeaseTest, AWriteAfterReleaseTakesTheLeaseTheOwnerAskedFor) {
  ASSERT_TRUE(lease_.acquire(alice1_, "alice@lab", 600.0, false).ok());
  ASSERT_TRUE(lease_.release(alice1_).ok());
  const auto t0 = clock_->now();
  ASSERT_TRUE(lease_.require(alice1_).value());
  lease_.confirm(alice1_);
  EXPECT_DOUBLE_EQ(lease_.holder()->lease_s, 600.0);
  EXPECT_EQ(lease_.holder()->expires, t0 + 600s);
  ASSERT_TRUE(lease_.release(alice1_).ok());
  // Another connection of the same owner (the next coilctl call) gets it too.
  lease_.closed(alice1_.id);
  ASSERT_TRUE(lease_.acquire(alice2_, "alice@lab", std::nullopt, false).ok());
  EXPECT_DOUBLE_EQ(lease_.holder()->lease_s, 600.0);
  EXPECT_EQ(lease_.describe(alice2_), "alice@lab (session 2, 127.0.0.1:1002)");
  EXPECT_EQ(lease_.describe(bob_), "session 3 (127.0.0.1:1003)");
}

TEST_F(ControlLeaseTest, LeaseOutOfRangeIsRefusedWithItsPath) {
  auto r = lease_.acquire(alice1_, "alice@lab", ControlLease::kMaxLease_s + 1, false);
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().reason, Reason::invalid_argument);
  EXPECT_EQ(r.error().path, "/params/lease_s");
  EXPECT_FALSE(lease_.holder());
}

}  // namespace
}  // namespace coil::daemon
