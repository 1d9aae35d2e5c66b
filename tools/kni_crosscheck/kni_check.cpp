// kni_check: drive an (emulated) Katana 450 with KNI 4.3 over TCP, and print per target the
// encoders KNI reads and the tool point from KNI's analytical kinematics (KatanaKinematics6M90G).
// usage: kni_check CONFIG.cfg IP PORT
// Protocol with the driver on stdin/stdout: lines starting "POSE " carry data; after each POSE
// line the program waits for one line on stdin before the next move.
#include "KNI/cdlSocket.h"
#include "KNI/cplSerial.h"
#include "KNI/kmlExt.h"
#include "KNI_InvKin/KatanaKinematics6M90G.h"
#include "common/MathHelperFunctions.h"

#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

static const int NTARGETS = 12;

int main(int argc, char** argv) {
	if (argc != 4) {
		std::cerr << "usage: kni_check CONFIG.cfg IP PORT\n";
		return 2;
	}
	std::cout.setf(std::ios::unitbuf);
	std::unique_ptr<CCdlSocket> device;
	std::unique_ptr<CCplSerialCRC> protocol;
	std::unique_ptr<CKatana> katana;
	try {
		device.reset(new CCdlSocket(argv[2], atoi(argv[3])));
		protocol.reset(new CCplSerialCRC());
		protocol->init(device.get());
		katana.reset(new CKatana());
		katana->create(argv[1], protocol.get());   // V per motor, C 0 32 (flush), B (type check)

		CKatBase* base = katana->GetBase();
		const TKatMFW* mfw = base->GetMFW();
		std::cout << "INFO master firmware (B): version " << (int)mfw->ver << " revision " << (int)mfw->rev << "\n";
		base->recvIDS();
		std::cout << "INFO identification (Y): '" << base->GetIDS()->strID << "'\n";
		base->recvECH();
		std::cout << "INFO echo (Z): '" << (char)base->GetECH()->echo << "'\n";
		const TKatMOT* mot = base->GetMOT();
		std::cout << "INFO model " << base->GetGNL()->modelName << " motors " << mot->cnt << " type " << katana->getNumberOfMotors() << "\n";
		for (int i = 0; i < mot->cnt; ++i) {
			const TMotSFW* s = mot->arr[i].GetSFW();
			std::cout << "INFO motor " << i + 1 << " slave firmware (V): version " << (int)s->version << " subversion "
			          << (int)s->subversion << " revision " << (int)s->revision << " type " << (int)s->type
			          << " subtype " << (int)s->subtype << "\n";
		}

		// KNI's own calibration (Katana 4xx: C 0 4 32000, then poll D 1 until status != 4)
		katana->calibrate();

		// The analytical kinematics, initialised exactly as CikBase::_initKinematics does for
		// mKinematics == 0, with the segment lengths KNI read from the config ([ENDEFFECTOR]).
		const TKatEFF* eff = base->GetEFF();
		KNI::KatanaKinematics::metrics length;
		for (int i = 0; i < katana->getNumberOfMotors() - 2; ++i) length.push_back(eff->arr_segment[i]);
		KNI::KatanaKinematics::parameter_container params;
		for (int i = 0; i < katana->getNumberOfMotors(); ++i) {
			const TMotInit* ip = mot->arr[i].GetInitialParameters();
			KNI::KinematicParameters j;
			j.epc = ip->encodersPerCycle;
			j.encOffset = ip->encoderOffset;
			j.angleOffset = ip->angleOffset;
			j.angleStop = ip->angleStop;
			j.rotDir = ip->rotationDirection;
			params.push_back(j);
		}
		std::cout << "INFO segments from config:";
		for (size_t i = 0; i < length.size(); ++i) std::cout << " " << length[i];
		std::cout << "\n";
		KNI::KatanaKinematics6M90G kin;
		kin.init(length, params);

		// Targets: per joint the KNI encoder range [min, max] (encoderOffset .. encoderOffset -
		// dir*epc*angleRange/360, as CMotBase::setInitialParameters computes it), 12 evenly
		// spaced levels from 5 % to 95 %, visited in a different order per joint
		// (level = (k*mult + shift) mod 12).
		const int mult[5] = {1, 5, 7, 11, 5};
		const int shift[5] = {0, 0, 0, 0, 3};
		int lo[5], hi[5];
		for (int j = 0; j < 5; ++j) {
			const TMotInit* ip = mot->arr[j].GetInitialParameters();
			int stop = ip->encoderOffset - ip->rotationDirection * static_cast<int>(ip->encodersPerCycle * (ip->angleRange / (2.0 * M_PI)));
			lo[j] = std::min(ip->encoderOffset, stop);
			hi[j] = std::max(ip->encoderOffset, stop);
			std::cout << "INFO joint " << j + 1 << " encoder range " << lo[j] << " .. " << hi[j] << "\n";
		}
		std::vector<int> after = katana->getRobotEncoders(true);
		std::cout << "INFO encoders after calibration:";
		for (size_t i = 0; i < after.size(); ++i) std::cout << " " << after[i];
		std::cout << "\n";

		for (int k = 0; k < NTARGETS; ++k) {
			std::vector<int> target(katana->getNumberOfMotors());
			for (int j = 0; j < 5; ++j) {
				int level = (k * mult[j] + shift[j]) % NTARGETS;
				double f = 0.05 + 0.90 * level / (NTARGETS - 1);
				target[j] = lo[j] + static_cast<int>(f * (hi[j] - lo[j]) + 0.5);
			}
			target[5] = katana->getMotorEncoders(5, true);  // the gripper stays where it is
			katana->moveRobotToEnc(target, true, 100, 60000);  // KNI's own wait (|target-pos| < 100)
			for (int j = 0; j < 5; ++j)                       // then: each joint settled (status 8)
				katana->waitForMotor(j, target[j], 100, 1, 60000);
			std::vector<int> enc = katana->getRobotEncoders(true);  // N 3
			std::vector<double> pose(6);
			kin.DK(pose, enc);
			std::printf("POSE %d target", k);
			for (int j = 0; j < 6; ++j) std::printf(" %d", target[j]);
			std::printf(" enc");
			for (int j = 0; j < 6; ++j) std::printf(" %d", enc[j]);
			std::printf(" xyz %.6f %.6f %.6f euler %.9f %.9f %.9f\n", pose[0], pose[1], pose[2], pose[3], pose[4], pose[5]);
			std::fflush(stdout);
			std::string line;
			if (!std::getline(std::cin, line)) break;
		}
	} catch (Exception& e) {
		std::cout << "ERROR KNI exception: " << e.message() << " (error number " << e.error_number() << ")\n";
		return 1;
	}
	std::cout << "DONE\n";
	return 0;
}
